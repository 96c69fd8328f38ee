//! Scopes: what a key may do. A key holds a list; a route or RPC needs one.

use std::fmt;
use std::str::FromStr;

/// One permission.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub enum Scope {
    /// Frames, keypoints, the robots list.
    Infer,
    /// Control sessions of one robot (`teleop:ROBOT_ID`) or of any (`teleop:*`, `None`).
    Teleop(Option<String>),
    /// Stop any robot, stop all.
    Estop,
    /// Resume another's latch, take over a session, model details, metrics.
    Admin,
}

impl Scope {
    /// Whether holding `self` grants `needed`. Only `teleop:*` covers other scopes (every
    /// `teleop:ROBOT_ID`); `admin` does not imply `infer` or `estop`, so each key's
    /// authority is exactly its list.
    ///
    /// ```
    /// use posebridge::auth::Scope;
    /// let so101 = Scope::Teleop(Some("so101".into()));
    /// assert!(Scope::Teleop(None).grants(&so101));
    /// assert!(so101.grants(&so101));
    /// assert!(!so101.grants(&Scope::Teleop(Some("ur5".into()))));
    /// assert!(!so101.grants(&Scope::Teleop(None)));
    /// assert!(!Scope::Admin.grants(&Scope::Infer));
    /// ```
    pub fn grants(&self, needed: &Scope) -> bool {
        match (self, needed) {
            (Scope::Teleop(None), Scope::Teleop(_)) => true,
            (held, needed) => held == needed,
        }
    }
}

impl fmt::Display for Scope {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Scope::Infer => f.write_str("infer"),
            Scope::Teleop(None) => f.write_str("teleop:*"),
            Scope::Teleop(Some(robot)) => write!(f, "teleop:{robot}"),
            Scope::Estop => f.write_str("estop"),
            Scope::Admin => f.write_str("admin"),
        }
    }
}

/// A scope that is not one of `infer`, `teleop:ROBOT_ID`, `teleop:*`, `estop`, `admin`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unknown scope {0:?}: expected infer, teleop:ROBOT_ID, teleop:*, estop or admin")]
pub struct UnknownScope(pub String);

impl FromStr for Scope {
    type Err = UnknownScope;

    /// ```
    /// use posebridge::auth::Scope;
    /// assert_eq!("teleop:*".parse(), Ok(Scope::Teleop(None)));
    /// assert_eq!("teleop:so101".parse(), Ok(Scope::Teleop(Some("so101".into()))));
    /// assert_eq!("teleop:cell-3.arm".parse(), Ok(Scope::Teleop(Some("cell-3.arm".into()))));
    /// assert!("teleop:".parse::<Scope>().is_err());
    /// assert!("root".parse::<Scope>().is_err());
    /// ```
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "infer" => Ok(Scope::Infer),
            "estop" => Ok(Scope::Estop),
            "admin" => Ok(Scope::Admin),
            "teleop:*" => Ok(Scope::Teleop(None)),
            _ => match s.strip_prefix("teleop:") {
                Some(robot) if valid_robot_id(robot) => Ok(Scope::Teleop(Some(robot.to_string()))),
                _ => Err(UnknownScope(crate::auth::truncated(s))),
            },
        }
    }
}

/// Key ids and robot ids in scopes: 1–64 of `[A-Za-z0-9_-]`.
///
/// ```
/// use posebridge::auth::scope::valid_name;
/// assert!(valid_name("so101") && valid_name(&"a".repeat(64)));
/// assert!(!valid_name("") && !valid_name(&"a".repeat(65)) && !valid_name("a.b"));
/// ```
pub fn valid_name(s: &str) -> bool {
    (1..=64).contains(&s.len())
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// Robot ids in `teleop:ROBOT_ID` (the teleop stream's `robot_id`): 1–64 of
/// `[A-Za-z0-9_.-]`.
///
/// ```
/// use posebridge::auth::scope::valid_robot_id;
/// assert!(valid_robot_id("so101") && valid_robot_id("cell-3.arm_1"));
/// assert!(!valid_robot_id("") && !valid_robot_id("a/b") && !valid_robot_id("*"));
/// ```
pub fn valid_robot_id(s: &str) -> bool {
    (1..=64).contains(&s.len())
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.')
}

/// Parses a comma-separated list (`infer,teleop:so101`).
pub fn parse_list(s: &str) -> Result<Vec<Scope>, UnknownScope> {
    s.split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(str::parse)
        .collect()
}
