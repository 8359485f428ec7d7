//! The keyboard loop: crossterm key events (raw mode) into a [`KeyboardState`].
//!
//! Raw mode is left, and the keyboard enhancement popped, on every way out: return, error and
//! panic (a [`TerminalGuard`] restores on drop, a panic hook before the message is printed).

use std::io::Write;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{Context, Result};
use crossterm::event::{
    self, Event, KeyCode, KeyEvent, KeyEventKind, KeyModifiers, KeyboardEnhancementFlags,
    PopKeyboardEnhancementFlags, PushKeyboardEnhancementFlags,
};
use crossterm::{execute, terminal};
use hdsac_online::human_map::{HumanDeviceConfig, Key, KeyboardState};
use hdsac_online::human_node::{DevicePoll, HumanNodeReport, HumanPublisher};

use super::HumanArgs;

/// Raw mode (and, where the terminal has it, key release reporting) for its lifetime.
struct TerminalGuard {
    enhanced: bool,
}

fn restore(enhanced: bool) {
    let mut out = std::io::stderr();
    if enhanced {
        // Best effort on the way out: nothing more can be done if the terminal is gone.
        let _ = execute!(out, PopKeyboardEnhancementFlags);
    }
    let _ = terminal::disable_raw_mode();
    let _ = out.flush();
}

impl TerminalGuard {
    fn enter() -> Result<Self> {
        terminal::enable_raw_mode().context("the keyboard needs a terminal (raw mode failed)")?;
        let enhanced = matches!(terminal::supports_keyboard_enhancement(), Ok(true))
            && execute!(
                std::io::stderr(),
                PushKeyboardEnhancementFlags(KeyboardEnhancementFlags::REPORT_EVENT_TYPES)
            )
            .is_ok();
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            restore(enhanced);
            previous(info);
        }));
        Ok(Self { enhanced })
    }
}

impl Drop for TerminalGuard {
    fn drop(&mut self) {
        restore(self.enhanced);
    }
}

/// What a key does.
enum Action {
    Key(Key),
    Quit,
    Nothing,
}

fn action(k: &KeyEvent) -> Action {
    match k.code {
        KeyCode::Char('c') if k.modifiers.contains(KeyModifiers::CONTROL) => Action::Quit,
        KeyCode::Esc | KeyCode::Char('q') => Action::Quit,
        KeyCode::Left | KeyCode::Char('a' | 'A') => Action::Key(Key::Left),
        KeyCode::Right | KeyCode::Char('d' | 'D') => Action::Key(Key::Right),
        KeyCode::Up | KeyCode::Char('w' | 'W') => Action::Key(Key::Throttle),
        KeyCode::Down | KeyCode::Char('s' | 'S') => Action::Key(Key::Brake),
        KeyCode::Char(' ') => Action::Key(Key::Engage),
        _ => Action::Nothing,
    }
}

/// Drives with the keyboard until q/Esc/Ctrl-C or `--duration`.
pub fn run(
    publisher: &mut HumanPublisher,
    args: &HumanArgs,
    cfg: &HumanDeviceConfig,
    stop: &AtomicBool,
) -> Result<HumanNodeReport> {
    eprintln!(
        "keyboard -> hdsac/v1/{}/human at {} Hz: arrows/WASD drive, Space held takes over, \
         q/Esc/Ctrl-C quits",
        args.vehicle_id, cfg.rate_hz
    );
    let guard = TerminalGuard::enter()?;
    if !guard.enhanced && !args.quiet {
        eprint!(
            "(this terminal reports no key releases: a key counts as held {} ms after its \
             last repeat)\r\n",
            cfg.keyboard.hold_ms
        );
    }
    let mut keys = KeyboardState::new(cfg.keyboard.clone(), guard.enhanced);
    let mut failure = None;
    let mut poll = |t: Duration| {
        loop {
            match event::poll(Duration::ZERO).and_then(|ready| {
                if ready {
                    event::read().map(Some)
                } else {
                    Ok(None)
                }
            }) {
                Ok(None) => break,
                Ok(Some(Event::Key(k))) => match (action(&k), k.kind) {
                    (Action::Quit, KeyEventKind::Press) => return DevicePoll::Quit,
                    (Action::Key(key), KeyEventKind::Press | KeyEventKind::Repeat) => {
                        keys.press(key, t);
                    }
                    (Action::Key(key), KeyEventKind::Release) => keys.release(key),
                    _ => {}
                },
                Ok(Some(Event::FocusLost)) => keys.release_all(),
                Ok(Some(_)) => {}
                Err(e) => {
                    failure = Some(e);
                    return DevicePoll::Quit;
                }
            }
        }
        DevicePoll::Sample(keys.sample(t))
    };
    let report = super::drive(publisher, cfg.rate_hz, stop, &mut poll, args.quiet);
    drop(guard);
    if let Some(e) = failure {
        return Err(e).context("reading the keyboard");
    }
    report
}
