//! The human station's mapping: device controls -> the human's action `[steer, throttle_brake]`
//! and whether the human is engaged (takes over). Pure: no device and no clock, so the device
//! loops of `hdsac human` stay thin and everything here is tested with made-up values and times.
//!
//! - Wheel and gamepad ([`PadMapping`], [`PadMapper`]): each control is named by a source,
//!   `code:N` (the platform's event code; on Linux the evdev `ABS_*` code of an axis, `BTN_*`
//!   of a button) or a gilrs name (`LeftStickX`, `RightTrigger2`, `South`, ...). The action is
//!   `[steer, throttle - brake]`. Engagement ([`Engagement`]): a takeover button held, or the
//!   steering or a pedal past its threshold, engages; it releases only once no button is held
//!   and every control is back inside its (smaller) release threshold for `release_ms`
//!   (hysteresis, so a hand resting on the wheel does not chatter).
//! - Keyboard ([`KeyboardState`]): arrows/WASD steer and drive, Space held engages (and, by
//!   default, any drive key held). Terminals without key-release events repeat a held key:
//!   there a key counts as held for `hold_ms` after its last press or repeat.

use std::collections::{HashMap, HashSet};
use std::time::Duration;

/// One sample of the human: what it would do and whether it is taking over.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HumanSample {
    /// `[steering, throttle_brake]`, both in [-1, 1]; steering positive to the left.
    pub action: [f32; 2],
    pub engaged: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum HumanMapError {
    #[error("human input config: {0}")]
    Parse(#[from] serde_json::Error),
    #[error("human input config: {0}")]
    Invalid(String),
}

/// How a control's raw value maps to its range.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AxisScale {
    /// Raw in [-1, 1] with the rest at 0 (wheel, stick) -> [-1, 1].
    #[default]
    Signed,
    /// Raw in [-1, 1] over the pedal's travel, -1 released (after `invert`) -> [0, 1].
    Pedal,
    /// Raw in [0, 1], 0 released (an analog trigger) -> [0, 1].
    Unit,
}

/// One control of a wheel or gamepad.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AxisMap {
    /// `code:N` or a gilrs axis/button name; empty: not mapped (always at rest).
    pub source: String,
    /// Negate the raw value first.
    pub invert: bool,
    /// Dead band next to the rest position, as a fraction of the range (removed, the rest
    /// rescaled so the full range is still reached).
    pub deadzone: f32,
    /// Multiplies the value (then clipped): 2 reaches full steering at half the wheel's turn.
    pub gain: f32,
    pub scale: AxisScale,
}

impl Default for AxisMap {
    fn default() -> Self {
        Self {
            source: String::new(),
            invert: false,
            deadzone: 0.0,
            gain: 1.0,
            scale: AxisScale::Signed,
        }
    }
}

impl AxisMap {
    fn new(source: &str, invert: bool, deadzone: f32, scale: AxisScale) -> Self {
        Self {
            source: source.into(),
            invert,
            deadzone,
            gain: 1.0,
            scale,
        }
    }

    /// The mapped value of `raw` (`None`: never reported, at rest): [-1, 1] for `Signed`,
    /// [0, 1] otherwise. Non-finite raw values count as rest.
    #[must_use]
    pub fn apply(&self, raw: Option<f32>) -> f32 {
        let Some(raw) = raw.filter(|v| v.is_finite()) else {
            return 0.0;
        };
        let v = if self.invert { -raw } else { raw };
        let dz = self.deadzone.clamp(0.0, 0.99);
        let band = |x: f32| ((x - dz) / (1.0 - dz)).max(0.0);
        match self.scale {
            AxisScale::Signed => {
                let m = band(v.abs().min(1.0));
                (v.signum() * m * self.gain).clamp(-1.0, 1.0)
            }
            AxisScale::Pedal => (band(((v + 1.0) / 2.0).clamp(0.0, 1.0)) * self.gain).min(1.0),
            AxisScale::Unit => (band(v.clamp(0.0, 1.0)) * self.gain).min(1.0),
        }
    }

    fn validate(&self, what: &str) -> Result<(), HumanMapError> {
        if !(0.0..1.0).contains(&self.deadzone) {
            return Err(HumanMapError::Invalid(format!(
                "{what}.deadzone = {} is outside [0, 1)",
                self.deadzone
            )));
        }
        if !(self.gain.is_finite() && self.gain > 0.0) {
            return Err(HumanMapError::Invalid(format!(
                "{what}.gain = {} must be positive",
                self.gain
            )));
        }
        Ok(())
    }
}

/// When the human counts as engaged (on mapped values: steering in [-1, 1], pedals in [0, 1]).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EngageConfig {
    /// |steering| beyond this engages.
    pub steer: f32,
    /// ... and below this (with everything else released) for `release_ms` releases.
    pub steer_release: f32,
    /// A pedal (throttle or brake) beyond this engages.
    pub pedal: f32,
    pub pedal_release: f32,
    /// How long every control must stay inside the release thresholds (and no takeover
    /// button held) before the human lets go.
    pub release_ms: u64,
}

impl Default for EngageConfig {
    fn default() -> Self {
        Self {
            steer: 0.05,
            steer_release: 0.02,
            pedal: 0.10,
            pedal_release: 0.04,
            release_ms: 300,
        }
    }
}

impl EngageConfig {
    fn validate(&self, what: &str) -> Result<(), HumanMapError> {
        let ok = |engage: f32, release: f32| {
            engage.is_finite() && release.is_finite() && (0.0..=engage).contains(&release)
        };
        if !ok(self.steer, self.steer_release) || !ok(self.pedal, self.pedal_release) {
            return Err(HumanMapError::Invalid(format!(
                "{what}.engage: release thresholds must be in [0, engage threshold] \
                 (steer {} / {}, pedal {} / {})",
                self.steer, self.steer_release, self.pedal, self.pedal_release
            )));
        }
        Ok(())
    }
}

/// The mapped controls at one instant.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Controls {
    pub steer: f32,
    pub throttle: f32,
    pub brake: f32,
    /// A takeover button is held.
    pub button: bool,
}

/// Engage/release with hysteresis.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Engagement {
    engaged: bool,
    /// Since when everything has been inside the release thresholds (while engaged).
    inside_since: Option<Duration>,
}

impl Engagement {
    /// Updates at time `t` (any monotonic origin) and returns whether the human is engaged.
    pub fn update(&mut self, cfg: &EngageConfig, c: &Controls, t: Duration) -> bool {
        let beyond =
            c.button || c.steer.abs() > cfg.steer || c.throttle > cfg.pedal || c.brake > cfg.pedal;
        let inside = !c.button
            && c.steer.abs() <= cfg.steer_release
            && c.throttle <= cfg.pedal_release
            && c.brake <= cfg.pedal_release;
        if !self.engaged {
            self.engaged = beyond;
            self.inside_since = None;
        } else if inside {
            let since = *self.inside_since.get_or_insert(t);
            if t.saturating_sub(since) >= Duration::from_millis(cfg.release_ms) {
                self.engaged = false;
                self.inside_since = None;
            }
        } else {
            self.inside_since = None;
        }
        self.engaged
    }

    #[must_use]
    pub fn engaged(&self) -> bool {
        self.engaged
    }
}

/// A wheel with pedals, or a gamepad.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PadMapping {
    /// Use the first connected device whose name contains this (case-insensitive); empty:
    /// the first one.
    pub name: String,
    pub steer: AxisMap,
    pub throttle: AxisMap,
    pub brake: AxisMap,
    /// Holding any of these engages (`code:N` or gilrs button names).
    pub takeover_buttons: Vec<String>,
    pub engage: EngageConfig,
}

impl Default for PadMapping {
    fn default() -> Self {
        Self::gamepad()
    }
}

impl PadMapping {
    /// Logitech G29 on Linux (hid-logitech, evdev codes): wheel `ABS_X`, throttle `ABS_Z`,
    /// brake `ABS_RZ` (the pedals report their maximum when released, hence `invert`), the
    /// two shift paddles (`BTN_TOP2`, `BTN_PINKIE`) as takeover buttons. Steering is inverted
    /// because turning the wheel right raises `ABS_X` and a positive action steers left.
    #[must_use]
    pub fn g29() -> Self {
        Self {
            name: String::new(),
            steer: AxisMap::new("code:0", true, 0.01, AxisScale::Signed),
            throttle: AxisMap::new("code:2", true, 0.02, AxisScale::Pedal),
            brake: AxisMap::new("code:5", true, 0.02, AxisScale::Pedal),
            takeover_buttons: vec!["code:292".into(), "code:293".into()],
            engage: EngageConfig::default(),
        }
    }

    /// A standard gamepad by gilrs' names: left stick steers, right trigger throttles, left
    /// trigger brakes, the shoulder buttons engage.
    #[must_use]
    pub fn gamepad() -> Self {
        Self {
            name: String::new(),
            steer: AxisMap::new("LeftStickX", true, 0.12, AxisScale::Signed),
            throttle: AxisMap::new("RightTrigger2", false, 0.05, AxisScale::Unit),
            brake: AxisMap::new("LeftTrigger2", false, 0.05, AxisScale::Unit),
            takeover_buttons: vec!["LeftTrigger".into(), "RightTrigger".into()],
            engage: EngageConfig {
                steer: 0.10,
                steer_release: 0.03,
                ..EngageConfig::default()
            },
        }
    }

    fn validate(&self, what: &str) -> Result<(), HumanMapError> {
        self.steer.validate(&format!("{what}.steer"))?;
        self.throttle.validate(&format!("{what}.throttle"))?;
        self.brake.validate(&format!("{what}.brake"))?;
        self.engage.validate(what)
    }
}

/// The values and buttons a wheel or gamepad reported last, by source name (a device loop
/// stores each event under both its `code:N` and its gilrs name).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PadState {
    values: HashMap<String, f32>,
    pressed: HashSet<String>,
}

impl PadState {
    pub fn set_value(&mut self, source: &str, value: f32) {
        self.values.insert(source.to_owned(), value);
    }

    pub fn set_pressed(&mut self, source: &str, pressed: bool) {
        if pressed {
            self.pressed.insert(source.to_owned());
        } else {
            self.pressed.remove(source);
        }
    }

    #[must_use]
    pub fn value(&self, source: &str) -> Option<f32> {
        self.values.get(source).copied()
    }

    #[must_use]
    pub fn is_pressed(&self, source: &str) -> bool {
        self.pressed.contains(source)
    }
}

/// `code:N` for a platform event code.
#[must_use]
pub fn code_source(code: u32) -> String {
    format!("code:{code}")
}

/// One wheel/gamepad event as a device loop hands it over: the platform code and, where the
/// driver layer knows one, the control's name.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PadEvent<'a> {
    /// An axis moved or an analog button changed.
    Value {
        code: u32,
        name: Option<&'a str>,
        value: f32,
    },
    Button {
        code: u32,
        name: Option<&'a str>,
        pressed: bool,
    },
}

impl PadState {
    /// Stores the event under `code:N` and under its name.
    pub fn apply(&mut self, event: PadEvent<'_>) {
        match event {
            PadEvent::Value { code, name, value } => {
                self.set_value(&code_source(code), value);
                if let Some(n) = name {
                    self.set_value(n, value);
                }
            }
            PadEvent::Button {
                code,
                name,
                pressed,
            } => {
                self.set_pressed(&code_source(code), pressed);
                if let Some(n) = name {
                    self.set_pressed(n, pressed);
                }
            }
        }
    }
}

/// A wheel or gamepad mapping with its engagement state.
#[derive(Clone, Debug)]
pub struct PadMapper {
    mapping: PadMapping,
    engagement: Engagement,
}

impl PadMapper {
    #[must_use]
    pub fn new(mapping: PadMapping) -> Self {
        Self {
            mapping,
            engagement: Engagement::default(),
        }
    }

    #[must_use]
    pub fn mapping(&self) -> &PadMapping {
        &self.mapping
    }

    /// The mapped controls of `state`.
    #[must_use]
    pub fn controls(&self, state: &PadState) -> Controls {
        let m = &self.mapping;
        let get = |a: &AxisMap| a.apply(state.value(&a.source));
        Controls {
            steer: get(&m.steer),
            throttle: get(&m.throttle),
            brake: get(&m.brake),
            button: m.takeover_buttons.iter().any(|b| state.is_pressed(b)),
        }
    }

    /// The human at time `t`.
    pub fn sample(&mut self, state: &PadState, t: Duration) -> HumanSample {
        let c = self.controls(state);
        let engaged = self.engagement.update(&self.mapping.engage, &c, t);
        HumanSample {
            action: [c.steer, (c.throttle - c.brake).clamp(-1.0, 1.0)],
            engaged,
        }
    }
}

/// The keys of the keyboard fallback.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Key {
    /// Left arrow or A.
    Left,
    /// Right arrow or D.
    Right,
    /// Up arrow or W.
    Throttle,
    /// Down arrow or S.
    Brake,
    /// Space: hold to take over.
    Engage,
}

impl Key {
    const ALL: [Key; 5] = [
        Key::Left,
        Key::Right,
        Key::Throttle,
        Key::Brake,
        Key::Engage,
    ];

    fn index(self) -> usize {
        self as usize
    }
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeyboardMapping {
    /// Steering while Left/Right is held (reached at `steer_rate` per second, back to 0 at the
    /// same rate once released).
    pub steer: f32,
    pub steer_rate: f32,
    /// Throttle while Up/W is held.
    pub throttle: f32,
    /// Brake while Down/S is held (wins over the throttle).
    pub brake: f32,
    /// Terminals that report no key releases: a key counts as held this long after its last
    /// press or auto-repeat (longer than the terminal's initial repeat delay).
    pub hold_ms: u64,
    /// Holding a drive key also engages (not only Space).
    pub drive_keys_engage: bool,
}

impl Default for KeyboardMapping {
    fn default() -> Self {
        Self {
            steer: 0.5,
            steer_rate: 4.0,
            throttle: 0.6,
            brake: 1.0,
            hold_ms: 550,
            drive_keys_engage: true,
        }
    }
}

impl KeyboardMapping {
    fn validate(&self) -> Result<(), HumanMapError> {
        let unit = |v: f32| v.is_finite() && (0.0..=1.0).contains(&v);
        if !(unit(self.steer) && unit(self.throttle) && unit(self.brake)) {
            return Err(HumanMapError::Invalid(
                "keyboard.steer/throttle/brake must be in [0, 1]".into(),
            ));
        }
        if !(self.steer_rate.is_finite() && self.steer_rate > 0.0) {
            return Err(HumanMapError::Invalid(
                "keyboard.steer_rate must be positive".into(),
            ));
        }
        Ok(())
    }
}

/// The keyboard fallback's state.
#[derive(Clone, Debug)]
pub struct KeyboardState {
    mapping: KeyboardMapping,
    /// The terminal reports releases: a key is held from press to release.
    release_events: bool,
    held: [bool; 5],
    last_seen: [Option<Duration>; 5],
    steer: f32,
    last_sample: Option<Duration>,
}

impl KeyboardState {
    #[must_use]
    pub fn new(mapping: KeyboardMapping, release_events: bool) -> Self {
        Self {
            mapping,
            release_events,
            held: [false; 5],
            last_seen: [None; 5],
            steer: 0.0,
            last_sample: None,
        }
    }

    /// A press or an auto-repeat of `key` at `t`.
    pub fn press(&mut self, key: Key, t: Duration) {
        let i = key.index();
        self.held[i] = true;
        self.last_seen[i] = Some(t);
    }

    pub fn release(&mut self, key: Key) {
        let i = key.index();
        self.held[i] = false;
        self.last_seen[i] = None;
    }

    /// Everything released (focus lost, quit).
    pub fn release_all(&mut self) {
        for k in Key::ALL {
            self.release(k);
        }
    }

    fn is_held(&self, key: Key, t: Duration) -> bool {
        let i = key.index();
        if self.release_events {
            return self.held[i];
        }
        self.last_seen[i]
            .is_some_and(|s| t.saturating_sub(s) <= Duration::from_millis(self.mapping.hold_ms))
    }

    /// The human at time `t`.
    pub fn sample(&mut self, t: Duration) -> HumanSample {
        let m = &self.mapping;
        let held = |k| self.is_held(k, t);
        let (left, right, up, down, space) = (
            held(Key::Left),
            held(Key::Right),
            held(Key::Throttle),
            held(Key::Brake),
            held(Key::Engage),
        );
        let target = m.steer * (f32::from(u8::from(left)) - f32::from(u8::from(right)));
        let dt = self
            .last_sample
            .map_or(0.0, |l| t.saturating_sub(l).as_secs_f32());
        self.last_sample = Some(t);
        let max_step = m.steer_rate * dt;
        self.steer += (target - self.steer).clamp(-max_step, max_step);
        let throttle_brake = if down {
            -m.brake
        } else if up {
            m.throttle
        } else {
            0.0
        };
        let driving = left || right || up || down;
        HumanSample {
            action: [self.steer.clamp(-1.0, 1.0), throttle_brake],
            engaged: space || (m.drive_keys_engage && driving),
        }
    }
}

/// Everything `hdsac human --config human.toml` sets.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HumanDeviceConfig {
    /// HumanInput messages per second.
    pub rate_hz: f64,
    /// `--device wheel` (defaults: Logitech G29).
    pub wheel: PadMapping,
    /// `--device gamepad` (defaults: a standard gamepad).
    pub gamepad: PadMapping,
    /// `--device keyboard`.
    pub keyboard: KeyboardMapping,
}

impl Default for HumanDeviceConfig {
    fn default() -> Self {
        Self {
            rate_hz: 50.0,
            wheel: PadMapping::g29(),
            gamepad: PadMapping::gamepad(),
            keyboard: KeyboardMapping::default(),
        }
    }
}

impl HumanDeviceConfig {
    /// The defaults with `overrides` (a parsed config file) laid over them key by key, so a
    /// file names only what differs (`[wheel.steer] gain = 2.0`); unknown keys are refused.
    ///
    /// # Errors
    /// [`HumanMapError`] for unknown keys, wrong types or out-of-range values.
    pub fn with_overrides(overrides: serde_json::Value) -> Result<Self, HumanMapError> {
        let mut base = serde_json::to_value(Self::default())?;
        merge(&mut base, overrides);
        let cfg: Self = serde_json::from_value(base)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// # Errors
    /// [`HumanMapError::Invalid`] naming the first bad value.
    pub fn validate(&self) -> Result<(), HumanMapError> {
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= 1000.0) {
            return Err(HumanMapError::Invalid(format!(
                "rate_hz = {} is outside (0, 1000]",
                self.rate_hz
            )));
        }
        self.wheel.validate("wheel")?;
        self.gamepad.validate("gamepad")?;
        self.keyboard.validate()
    }
}

/// Lays `over` onto `base`: objects key by key, everything else replaced.
fn merge(base: &mut serde_json::Value, over: serde_json::Value) {
    match (base, over) {
        (serde_json::Value::Object(b), serde_json::Value::Object(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() < 1e-5
    }

    #[test]
    fn axes_map_with_inversion_deadzone_gain_and_scale() {
        let steer = AxisMap::new("code:0", true, 0.1, AxisScale::Signed);
        assert_eq!(steer.apply(None), 0.0);
        assert_eq!(steer.apply(Some(f32::NAN)), 0.0);
        assert_eq!(steer.apply(Some(0.05)), 0.0, "inside the dead band");
        assert!(close(steer.apply(Some(1.0)), -1.0), "inverted, full range");
        assert!(
            close(steer.apply(Some(-0.55)), 0.5),
            "rescaled past the band"
        );
        let geared = AxisMap {
            gain: 2.0,
            deadzone: 0.0,
            ..steer.clone()
        };
        assert!(close(geared.apply(Some(-0.25)), 0.5));
        assert!(close(geared.apply(Some(-0.9)), 1.0), "clipped");

        // A G29 pedal: released reports +1 (255), fully pressed -1 (0).
        let pedal = AxisMap::new("code:2", true, 0.0, AxisScale::Pedal);
        assert!(close(pedal.apply(Some(1.0)), 0.0));
        assert!(close(pedal.apply(Some(0.0)), 0.5));
        assert!(close(pedal.apply(Some(-1.0)), 1.0));
        assert_eq!(pedal.apply(None), 0.0, "never reported: released");

        let trigger = AxisMap::new("RightTrigger2", false, 0.2, AxisScale::Unit);
        assert_eq!(trigger.apply(Some(0.1)), 0.0);
        assert!(close(trigger.apply(Some(0.6)), 0.5));
        assert!(close(trigger.apply(Some(1.0)), 1.0));
    }

    #[test]
    fn engagement_has_hysteresis_and_a_release_delay() {
        let cfg = EngageConfig {
            steer: 0.1,
            steer_release: 0.05,
            pedal: 0.2,
            pedal_release: 0.1,
            release_ms: 100,
        };
        let mut e = Engagement::default();
        let steer = |s| Controls {
            steer: s,
            ..Controls::default()
        };
        assert!(!e.update(&cfg, &steer(0.08), ms(0)), "below the threshold");
        assert!(e.update(&cfg, &steer(-0.12), ms(10)), "wheel turned");
        assert!(
            e.update(&cfg, &steer(0.07), ms(20)),
            "between: stays engaged"
        );
        assert!(e.update(&cfg, &steer(0.04), ms(30)), "inside, not for long");
        assert!(
            e.update(&cfg, &steer(0.07), ms(100)),
            "out again: timer reset"
        );
        assert!(e.update(&cfg, &steer(0.0), ms(110)));
        assert!(e.update(&cfg, &steer(0.0), ms(200)));
        assert!(!e.update(&cfg, &steer(0.0), ms(210)), "inside for 100 ms");
        assert!(
            !e.update(&cfg, &steer(0.07), ms(220)),
            "not past the threshold"
        );

        let brake = Controls {
            brake: 0.3,
            ..Controls::default()
        };
        assert!(e.update(&cfg, &brake, ms(300)), "pedal pressed");
        let button = Controls {
            button: true,
            ..Controls::default()
        };
        let mut b = Engagement::default();
        assert!(b.update(&cfg, &button, ms(0)));
        assert!(b.update(&cfg, &button, ms(1000)), "held");
        assert!(b.update(&cfg, &Controls::default(), ms(1001)));
        assert!(!b.update(&cfg, &Controls::default(), ms(1101)), "released");
    }

    #[test]
    fn a_g29_maps_wheel_pedals_and_paddles() {
        let mut m = PadMapper::new(PadMapping::g29());
        let mut s = PadState::default();
        // At rest: pedals report released (+1), wheel centred.
        s.set_value("code:0", 0.0);
        s.set_value("code:2", 1.0);
        s.set_value("code:5", 1.0);
        assert_eq!(m.sample(&s, ms(0)), HumanSample::default());
        // Wheel a quarter to the right, throttle half down: engaged, steering right.
        s.set_value("code:0", 0.25);
        s.set_value("code:2", 0.0);
        let h = m.sample(&s, ms(20));
        assert!(h.engaged);
        assert!(h.action[0] < -0.2 && h.action[0] > -0.25, "{h:?}");
        assert!(close(h.action[1], (0.5 - 0.02) / 0.98), "{h:?}");
        // Brake fully while throttling: brake wins in the sum.
        s.set_value("code:5", -1.0);
        assert!(m.sample(&s, ms(40)).action[1] < -0.4);
        // Everything released: engaged until the release delay has passed.
        s.set_value("code:0", 0.0);
        s.set_value("code:2", 1.0);
        s.set_value("code:5", 1.0);
        assert!(m.sample(&s, ms(60)).engaged);
        assert!(!m.sample(&s, ms(400)).engaged);
        // A paddle held engages with nothing else moved; the action is the controls (rest).
        s.set_pressed("code:292", true);
        let h = m.sample(&s, ms(420));
        assert!(h.engaged);
        assert_eq!(h.action, [0.0, 0.0]);
        s.set_pressed("code:292", false);
        assert!(m.sample(&s, ms(800)).engaged, "the release delay");
        assert!(!m.sample(&s, ms(1100)).engaged);
    }

    #[test]
    fn events_are_stored_under_their_code_and_their_name() {
        let mut s = PadState::default();
        s.apply(PadEvent::Value {
            code: 2,
            name: None,
            value: 0.5,
        });
        s.apply(PadEvent::Value {
            code: 0,
            name: Some("LeftStickX"),
            value: -0.25,
        });
        s.apply(PadEvent::Button {
            code: 310,
            name: Some("LeftTrigger"),
            pressed: true,
        });
        assert_eq!(s.value("code:2"), Some(0.5));
        assert_eq!(s.value("code:0"), Some(-0.25));
        assert_eq!(s.value("LeftStickX"), Some(-0.25));
        assert!(s.is_pressed("code:310") && s.is_pressed("LeftTrigger"));
        s.apply(PadEvent::Button {
            code: 310,
            name: Some("LeftTrigger"),
            pressed: false,
        });
        assert!(!s.is_pressed("code:310") && !s.is_pressed("LeftTrigger"));
        let mut m = PadMapper::new(PadMapping::gamepad());
        s.set_value("LeftStickX", -1.0);
        s.set_value("RightTrigger2", 1.0);
        let h = m.sample(&s, ms(0));
        assert!(h.engaged);
        assert!(close(h.action[0], 1.0), "stick left steers left: {h:?}");
        assert!(close(h.action[1], 1.0));
    }

    #[test]
    fn the_keyboard_ramps_steering_and_engages_while_keys_are_held() {
        // A terminal without release events: keys expire after hold_ms.
        let mut k = KeyboardState::new(KeyboardMapping::default(), false);
        assert_eq!(k.sample(ms(0)), HumanSample::default());
        k.press(Key::Left, ms(0));
        let h = k.sample(ms(50));
        assert!(h.engaged, "a drive key engages by default");
        assert!(close(h.action[0], 0.2), "4/s for 50 ms: {h:?}");
        assert!(
            close(k.sample(ms(500)).action[0], 0.5),
            "reached the target"
        );
        k.press(Key::Throttle, ms(500));
        assert!(close(k.sample(ms(510)).action[1], 0.6));
        k.press(Key::Brake, ms(520));
        assert!(close(k.sample(ms(530)).action[1], -1.0), "brake wins");
        // No repeats any more: everything expires after 550 ms, steering returns to 0.
        let h = k.sample(ms(1200));
        assert!(!h.engaged);
        assert_eq!(h.action, [0.0, 0.0]);

        // With release events and drive keys not engaging: only Space engages.
        let mapping = KeyboardMapping {
            drive_keys_engage: false,
            ..KeyboardMapping::default()
        };
        let mut k = KeyboardState::new(mapping, true);
        k.sample(ms(0));
        k.press(Key::Right, ms(0));
        assert!(
            !k.sample(ms(5000)).engaged,
            "held without repeats, not engaged"
        );
        assert!(close(k.sample(ms(5000)).action[0], -0.5));
        k.press(Key::Engage, ms(5000));
        assert!(k.sample(ms(9000)).engaged);
        k.release(Key::Engage);
        assert!(!k.sample(ms(9001)).engaged);
        k.release_all();
        assert!(close(k.sample(ms(9101)).action[0], -0.1), "ramping back");
    }

    #[test]
    fn a_config_file_overrides_only_what_it_names_and_is_checked() {
        let over = serde_json::json!({
            "rate_hz": 30.0,
            "wheel": { "steer": { "gain": 2.0 }, "takeover_buttons": ["code:288"] },
        });
        let c = HumanDeviceConfig::with_overrides(over).unwrap();
        assert_eq!(c.rate_hz, 30.0);
        assert_eq!(c.wheel.steer.gain, 2.0);
        assert_eq!(c.wheel.steer.source, "code:0", "the G29 default stays");
        assert_eq!(c.wheel.takeover_buttons, ["code:288"]);
        assert_eq!(c.gamepad, PadMapping::gamepad());
        for bad in [
            serde_json::json!({ "wheel": { "steer": { "sorce": "code:1" } } }),
            serde_json::json!({ "rate_hz": 0.0 }),
            serde_json::json!({ "gamepad": { "steer": { "deadzone": 1.0 } } }),
            serde_json::json!({ "wheel": { "engage": { "steer": 0.1, "steer_release": 0.2 } } }),
            serde_json::json!({ "keyboard": { "brake": 2.0 } }),
        ] {
            assert!(
                HumanDeviceConfig::with_overrides(bad.clone()).is_err(),
                "{bad}"
            );
        }
    }
}
