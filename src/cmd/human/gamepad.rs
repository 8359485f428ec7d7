//! The wheel/gamepad loop: gilrs events into a [`PadState`], sampled by the [`PadMapper`].

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{Context, Result};
use gilrs::{Axis, Button, EventType, GamepadId, Gilrs, GilrsBuilder};
use hdsac_online::human_map::{PadEvent, PadMapper, PadMapping, PadState, code_source};
use hdsac_online::human_node::{DevicePoll, HumanNodeReport, HumanPublisher};

use super::HumanArgs;

fn open() -> Result<Gilrs> {
    // No gilrs filters (its dead zones sit around the middle of a pedal's travel): the mapping
    // does all of that.
    GilrsBuilder::new()
        .with_default_filters(false)
        .build()
        .map_err(|e| anyhow::anyhow!("cannot open the input devices (gilrs): {e}"))
}

/// The event code as a mapping names it: the platform code's low 16 bits (on Linux the evdev
/// `ABS_*`/`BTN_*` code).
fn code(c: gilrs::ev::Code) -> String {
    code_source(c.into_u32() & 0xffff)
}

/// `hdsac human --list`.
pub fn list() -> Result<()> {
    let gilrs = open()?;
    let mut n = 0;
    for (id, g) in gilrs.gamepads() {
        n += 1;
        println!("{id}: {} (os name {:?})", g.name(), g.os_name());
    }
    if n == 0 {
        println!("no wheel or gamepad connected");
    }
    Ok(())
}

/// `hdsac human --probe`: every event with the names a mapping can use.
pub fn probe() -> Result<()> {
    let mut gilrs = open()?;
    eprintln!("move the controls (Ctrl-C stops); a mapping names a control by either source");
    loop {
        let Some(ev) = gilrs.next_event_blocking(Some(Duration::from_millis(500))) else {
            continue;
        };
        let who = gilrs.gamepad(ev.id).name().to_owned();
        match ev.event {
            EventType::AxisChanged(axis, v, c) => {
                println!(
                    "{who}: axis   {:<10} {:<14} {v:+.3}",
                    code(c),
                    named_axis(axis)
                );
            }
            EventType::ButtonChanged(b, v, c) => {
                println!(
                    "{who}: value  {:<10} {:<14} {v:+.3}",
                    code(c),
                    named_button(b)
                );
            }
            EventType::ButtonPressed(b, c) => {
                println!("{who}: press  {:<10} {}", code(c), named_button(b));
            }
            EventType::ButtonReleased(b, c) => {
                println!("{who}: release {:<9} {}", code(c), named_button(b));
            }
            EventType::Connected => println!("{who}: connected"),
            EventType::Disconnected => println!("{who}: disconnected"),
            _ => {}
        }
    }
}

fn named_axis(a: Axis) -> String {
    if a == Axis::Unknown {
        String::new()
    } else {
        format!("{a:?}")
    }
}

fn named_button(b: Button) -> String {
    if b == Button::Unknown {
        String::new()
    } else {
        format!("{b:?}")
    }
}

/// The first connected device whose name contains `filter` (case-insensitive).
fn pick(gilrs: &Gilrs, filter: &str) -> Result<(GamepadId, String)> {
    let want = filter.to_lowercase();
    let all: Vec<(GamepadId, String, String)> = gilrs
        .gamepads()
        .map(|(id, g)| (id, g.name().to_owned(), g.os_name().to_owned()))
        .collect();
    all.iter()
        .find(|(_, name, os)| {
            want.is_empty()
                || name.to_lowercase().contains(&want)
                || os.to_lowercase().contains(&want)
        })
        .map(|(id, name, _)| (*id, name.clone()))
        .with_context(|| {
            let names: Vec<&str> = all.iter().map(|(_, n, _)| n.as_str()).collect();
            if names.is_empty() {
                "no wheel or gamepad connected (gilrs sees none; on Linux the user needs read \
                 access to /dev/input/event*)"
                    .to_owned()
            } else {
                format!("no connected device's name contains {filter:?}; connected: {names:?}")
            }
        })
}

/// Folds one event of the chosen device into `state`; `false` when the device went away.
fn apply(state: &mut PadState, event: EventType) -> bool {
    let axis_name = |a: Axis| (a != Axis::Unknown).then(|| format!("{a:?}"));
    let button_name = |b: Button| (b != Button::Unknown).then(|| format!("{b:?}"));
    let raw = |c: gilrs::ev::Code| c.into_u32() & 0xffff;
    match event {
        EventType::AxisChanged(a, value, c) => state.apply(PadEvent::Value {
            code: raw(c),
            name: axis_name(a).as_deref(),
            value,
        }),
        EventType::ButtonChanged(b, value, c) => state.apply(PadEvent::Value {
            code: raw(c),
            name: button_name(b).as_deref(),
            value,
        }),
        EventType::ButtonPressed(b, c) | EventType::ButtonReleased(b, c) => {
            state.apply(PadEvent::Button {
                code: raw(c),
                name: button_name(b).as_deref(),
                pressed: matches!(event, EventType::ButtonPressed(..)),
            });
        }
        EventType::Disconnected => return false,
        _ => {}
    }
    true
}

/// This build reads wheels and gamepads (the `gamepad` feature is on).
#[allow(clippy::unnecessary_wraps)] // the same signature as the build without the feature
pub fn available() -> Result<()> {
    Ok(())
}

/// Drives with a wheel or gamepad until Ctrl-C, `--duration` or the device disconnects.
pub fn run(
    publisher: &mut HumanPublisher,
    args: &HumanArgs,
    kind: &str,
    mapping: PadMapping,
    rate_hz: f64,
    stop: &AtomicBool,
) -> Result<HumanNodeReport> {
    let mut gilrs = open()?;
    let (id, name) = pick(&gilrs, &mapping.name)?;
    eprintln!(
        "{kind} {name:?} -> hdsac/v1/{}/human at {rate_hz} Hz (Ctrl-C stops)",
        args.vehicle_id
    );
    publisher.set_device(format!("{kind}:{name}"));
    let mut mapper = PadMapper::new(mapping);
    let mut state = PadState::default();
    let mut lost = false;
    let mut poll = |t: Duration| {
        while let Some(ev) = gilrs.next_event() {
            if ev.id == id && !apply(&mut state, ev.event) {
                lost = true;
            }
        }
        if lost {
            DevicePoll::Quit
        } else {
            DevicePoll::Sample(mapper.sample(&state, t))
        }
    };
    let report = super::drive(publisher, rate_hz, stop, &mut poll, args.quiet)?;
    if lost {
        anyhow::bail!("{kind} {name:?} disconnected (released the vehicle)");
    }
    Ok(report)
}
