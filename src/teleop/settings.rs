//! A session's settings: what a client asks for, checked against the server's bounds
//! (every refusal names its field).

use std::time::Duration;

use crate::request::InvalidInput;
use crate::robot::retarget::RetargetMode;

use super::filter::OneEuroParams;
use super::types::MeasuredState;

/// The longest `client_id` (bytes); a longer one is refused, not truncated.
pub const MAX_CLIENT_ID: usize = 128;
/// The longest `robot_id` (bytes, `[A-Za-z0-9_.-]`).
pub const MAX_ROBOT_ID: usize = 64;
/// The longest e-stop or StopAll `reason` (bytes).
pub const MAX_REASON: usize = 256;

/// Refuses a `robot_id` (named `field`) that is not 1..=[`MAX_ROBOT_ID`] bytes of
/// `[A-Za-z0-9_.-]`: ids travel in URL paths and headers and key the shard map, so they
/// stay plain.
///
/// ```
/// use posebridge::teleop::settings::check_robot_id;
/// assert!(check_robot_id("robot_id", "arm-1.left").is_ok());
/// assert_eq!(check_robot_id("robot_id", "arm 1").unwrap_err().field, "robot_id");
/// assert!(check_robot_id("robot_id", "").is_err());
/// ```
pub fn check_robot_id(field: &str, robot_id: &str) -> Result<(), InvalidInput> {
    let ok = (1..=MAX_ROBOT_ID).contains(&robot_id.len())
        && robot_id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"_.-".contains(&b));
    if ok {
        Ok(())
    } else {
        Err(InvalidInput::new(
            field,
            format!("1 to {MAX_ROBOT_ID} bytes of [A-Za-z0-9_.-]"),
        ))
    }
}

/// What a client chose for its session, validated against the server's bounds.
#[derive(Clone, Debug, PartialEq)]
pub struct SessionSettings {
    pub robot: String,
    /// The physical robot (default: the robot's name).
    pub robot_id: String,
    /// Take the robot over from the session holding it (if the server allows it).
    pub take_over: bool,
    pub mode: RetargetMode,
    pub client_id: String,
    pub hold_timeout: Duration,
    /// `None`: raw keypoints.
    pub filter: Option<OneEuroParams>,
    /// Scales the robot's velocity and acceleration limits, (0, 1].
    pub speed_scale: f64,
    pub detect_every_frame: bool,
    /// A robot hand driven by the operator's hand, if any.
    pub hand: Option<HandSettings>,
    /// The least time between processed inputs (`max_rate_hz`), if limited.
    pub min_interval: Option<Duration>,
}

/// A session's robot hand.
#[derive(Clone, Debug, PartialEq)]
pub struct HandSettings {
    pub robot: String,
    pub mode: crate::robot::hand::HandMode,
    /// The person's hand that drives it.
    pub side: crate::pose::topology::Side,
}

/// A session request as a client sends it; zeros mean "the server's default".
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SessionRequest {
    pub robot: String,
    /// Empty: the robot's name.
    pub robot_id: String,
    pub take_over: bool,
    /// The robot's measured state at the start (required unless the server allows a
    /// start from home).
    pub robot_state: Option<MeasuredState>,
    pub mode: RetargetMode,
    pub client_id: String,
    pub hold_timeout_ms: u32,
    pub filter: Option<OneEuroParams>,
    pub disable_filter: bool,
    pub speed_scale: f32,
    pub detect_every_frame: bool,
    /// Empty for none.
    pub hand_robot: String,
    /// "", "vector" or "direct".
    pub hand_mode: String,
    /// "", "right" or "left".
    pub hand_side: String,
    /// 0 for unlimited.
    pub max_rate_hz: f32,
}

impl SessionRequest {
    /// Fills defaults and checks every value against the server's bounds.
    ///
    /// ```
    /// use posebridge::config::TeleopConfig;
    /// use posebridge::teleop::settings::SessionRequest;
    /// let c = TeleopConfig::default();
    /// let ok = SessionRequest { robot: "ur5e".into(), ..Default::default() };
    /// assert_eq!(ok.settings(&c).unwrap().hold_timeout.as_millis(), 100); // the default
    /// let at_max = SessionRequest { hold_timeout_ms: 1000, ..ok.clone() };
    /// assert!(at_max.settings(&c).is_ok());
    /// let over = SessionRequest { hold_timeout_ms: 1001, ..ok.clone() };
    /// assert_eq!(over.settings(&c).unwrap_err().field, "config.hold_timeout_ms");
    /// let fast = SessionRequest { speed_scale: 1.5, ..ok.clone() };
    /// assert_eq!(fast.settings(&c).unwrap_err().field, "config.speed_scale");
    /// assert_eq!(ok.settings(&c).unwrap().robot_id, "ur5e"); // the robot's name
    /// let long = SessionRequest { client_id: "x".repeat(129), ..ok.clone() };
    /// assert_eq!(long.settings(&c).unwrap_err().field, "config.client_id");
    /// let odd = SessionRequest { robot_id: "arm 1".into(), ..ok };
    /// assert_eq!(odd.settings(&c).unwrap_err().field, "config.robot_id");
    /// ```
    pub fn settings(
        &self,
        bounds: &crate::config::TeleopConfig,
    ) -> Result<SessionSettings, InvalidInput> {
        if self.robot.is_empty() {
            return Err(InvalidInput::new(
                "config.robot",
                "name a robot (ListRobots)",
            ));
        }
        if self.client_id.len() > MAX_CLIENT_ID {
            return Err(InvalidInput::new(
                "config.client_id",
                format!("{} bytes; at most {MAX_CLIENT_ID}", self.client_id.len()),
            ));
        }
        let robot_id = if self.robot_id.is_empty() {
            self.robot.clone()
        } else {
            self.robot_id.clone()
        };
        // Empty only when the robot is too: that is refused as an unknown robot, by name.
        if !robot_id.is_empty() {
            check_robot_id("config.robot_id", &robot_id)?;
        }
        let hold = match self.hold_timeout_ms {
            0 => bounds.hold_timeout_ms,
            ms => ms as u64,
        };
        let hold_ok = (bounds.min_hold_timeout_ms..=bounds.max_hold_timeout_ms).contains(&hold);
        if !hold_ok {
            return Err(InvalidInput::new(
                "config.hold_timeout_ms",
                format!(
                    "{hold} ms is outside the server's [{}, {}] ms",
                    bounds.min_hold_timeout_ms, bounds.max_hold_timeout_ms
                ),
            ));
        }
        let speed_scale = match self.speed_scale {
            0.0 => 1.0,
            s => s as f64,
        };
        let speed_ok = speed_scale > 0.0 && speed_scale <= 1.0;
        if !speed_ok {
            return Err(InvalidInput::new("config.speed_scale", "must be in (0, 1]"));
        }
        let filter = if self.disable_filter {
            None
        } else {
            let p = self.filter.unwrap_or_default();
            let d = OneEuroParams::default();
            let or = |v: f64, default: f64| if v == 0.0 { default } else { v };
            let p = OneEuroParams {
                min_cutoff: or(p.min_cutoff, d.min_cutoff),
                beta: p.beta,
                d_cutoff: or(p.d_cutoff, d.d_cutoff),
            };
            let p = if self.filter.is_none() { d } else { p };
            let ok = (0.001..=100.0).contains(&p.min_cutoff)
                && (0.0..=1000.0).contains(&p.beta)
                && (0.001..=100.0).contains(&p.d_cutoff);
            if !ok {
                return Err(InvalidInput::new(
                    "config.filter",
                    "min_cutoff and d_cutoff in [0.001, 100] Hz, beta in [0, 1000]",
                ));
            }
            Some(p)
        };
        let hand = if self.hand_robot.is_empty() {
            None
        } else {
            let mode = crate::robot::hand::HandMode::parse(&self.hand_mode).ok_or_else(|| {
                InvalidInput::new(
                    "config.hand_mode",
                    format!("{:?}: use vector or direct", self.hand_mode),
                )
            })?;
            let side = crate::robot::hand::parse_side(&self.hand_side).ok_or_else(|| {
                InvalidInput::new(
                    "config.hand_side",
                    format!("{:?}: use right or left", self.hand_side),
                )
            })?;
            Some(HandSettings {
                robot: self.hand_robot.clone(),
                mode,
                side,
            })
        };
        let min_interval = match self.max_rate_hz {
            0.0 => None,
            hz if (1.0..=240.0).contains(&hz) => Some(Duration::from_secs_f64(1.0 / hz as f64)),
            hz => {
                return Err(InvalidInput::new(
                    "config.max_rate_hz",
                    format!("{hz} Hz is outside [1, 240] (0 for unlimited)"),
                ))
            }
        };
        Ok(SessionSettings {
            robot_id,
            take_over: self.take_over,
            min_interval,
            hand,
            robot: self.robot.clone(),
            mode: self.mode,
            client_id: self.client_id.clone(),
            hold_timeout: Duration::from_millis(hold),
            filter,
            speed_scale,
            detect_every_frame: self.detect_every_frame,
        })
    }
}
