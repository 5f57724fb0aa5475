//! The rules of the MQTT front of `fleet-bridge`: who may connect, and what each MQTT
//! identity may publish and subscribe to. Plain functions, no I/O: the server
//! ([`crate::bridge`]) asks them about every packet.
//!
//! # Identities
//!
//! An MQTT client names itself with the CONNECT packet's user name and proves it with the
//! password. The users file (`mqtt-users.txt` of a lab folder, mode 0600) holds one
//! `user:password` pair per line. Two kinds of user mean something to the bridge:
//!
//! | user | may publish | may subscribe to |
//! |---|---|---|
//! | `robot-<n>` (n one of the fleet's robots) | `robot/<n>/{scan,pose,status,telemetry,info}` | `robot/<n>/path`, `control` |
//! | `viewer` (and `viewer-<anything>`) | nothing | `control` and any filter below `robot/` |
//!
//! Any other user in the file is refused at CONNECT, as is a wrong password. Robot n's
//! password proves robot n: robot 1 can neither publish robot 0's scans nor read robot
//! 0's paths, nor send `control` (only operators do, over Zenoh).
//!
//! # Topics
//!
//! MQTT topic `t` is Zenoh key `<root>/t` (the same table as [`protocol::keys`]). In a
//! subscription, `+` becomes `*` and `#` becomes `**`.

use protocol::RobotId;
use protocol::keys::{KeySpace, Topic};
use std::collections::BTreeMap;

/// Who an MQTT client is, once its password matched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum MqttIdentity {
    /// Robot n: publishes its own robot topics, reads its own path and `control`.
    Robot(RobotId),
    /// A read-only observer (an operator's `mosquitto_sub`, a test).
    Viewer,
}

impl std::fmt::Display for MqttIdentity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Robot(r) => write!(f, "robot-{r}"),
            Self::Viewer => f.write_str("viewer"),
        }
    }
}

/// Why a CONNECT was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConnectRefusal {
    /// No user name and password in the CONNECT packet.
    #[error("no user name and password (every client must log in)")]
    NoLogin,
    /// The user is not in the users file, or the password does not match it.
    #[error("user `{0}`: unknown user or wrong password")]
    BadCredentials(String),
    /// A known user that is neither `robot-<n>` nor `viewer`.
    #[error("user `{0}` is neither robot-<n> nor viewer")]
    NoRole(String),
    /// `robot-<n>` for a robot outside the bridge's `robots`.
    #[error("user `{user}`: robot {robot} is not one of this bridge's robots")]
    NotAFleetRobot {
        /// The user name.
        user: String,
        /// The robot it names.
        robot: RobotId,
    },
}

/// The users file, parsed: user name to password.
#[derive(Clone, Default, PartialEq, Eq)]
pub struct Users(BTreeMap<String, String>);

impl std::fmt::Debug for Users {
    // Never the passwords (a debug log of the configuration must not leak them).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_tuple("Users").field(&self.0.keys().collect::<Vec<_>>()).finish()
    }
}

/// A line of the users file that is not `user:password`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("line {line}: {reason}")]
pub struct UsersError {
    /// 1-based line number.
    pub line: usize,
    /// What is wrong with it.
    pub reason: String,
}

impl Users {
    /// Parses `user:password` lines; blank lines and lines starting with `#` are skipped.
    /// A user named twice, an empty user or password, or a line without `:` is an error
    /// (a typo must not silently lock a robot out or let a second password in).
    ///
    /// ```
    /// use deploy::mqtt::Users;
    /// let users = Users::parse("# robots\nrobot-0:s3cret\nviewer:look\n").unwrap();
    /// assert_eq!(users.len(), 2);
    /// assert!(Users::parse("robot-0\n").is_err());
    /// assert!(Users::parse("robot-0:a\nrobot-0:b\n").is_err());
    /// ```
    pub fn parse(text: &str) -> Result<Self, UsersError> {
        let mut users = BTreeMap::new();
        for (i, line) in text.lines().enumerate() {
            let line = line.trim_end_matches('\r');
            let bad = |reason: &str| UsersError { line: i + 1, reason: reason.to_string() };
            if line.trim().is_empty() || line.trim_start().starts_with('#') {
                continue;
            }
            let Some((user, password)) = line.split_once(':') else {
                return Err(bad("expected user:password"));
            };
            if user.is_empty() || password.is_empty() {
                return Err(bad("empty user or password"));
            }
            if users.insert(user.to_string(), password.to_string()).is_some() {
                return Err(bad(&format!("user `{user}` named twice")));
            }
        }
        Ok(Self(users))
    }

    /// How many users.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The password of `user`, if it is one.
    pub fn password(&self, user: &str) -> Option<&str> {
        self.0.get(user).map(String::as_str)
    }

    /// Checks a CONNECT's login against the file and the fleet's robots, and says who the
    /// client is.
    ///
    /// ```
    /// use deploy::mqtt::{MqttIdentity, Users};
    /// use protocol::RobotId;
    /// let users = Users::parse("robot-1:pw1\nviewer:v\n").unwrap();
    /// let robots = [RobotId(0), RobotId(1)];
    /// assert_eq!(users.authenticate(Some(("robot-1", "pw1")), &robots), Ok(MqttIdentity::Robot(RobotId(1))));
    /// assert!(users.authenticate(Some(("robot-1", "pw0")), &robots).is_err());
    /// assert!(users.authenticate(None, &robots).is_err());
    /// assert_eq!(users.authenticate(Some(("viewer", "v")), &robots), Ok(MqttIdentity::Viewer));
    /// ```
    pub fn authenticate(
        &self,
        login: Option<(&str, &str)>,
        robots: &[RobotId],
    ) -> Result<MqttIdentity, ConnectRefusal> {
        let Some((user, password)) = login else { return Err(ConnectRefusal::NoLogin) };
        let known = self.password(user);
        // Compare every byte of the longer one whatever matches, so the time taken says
        // nothing about how much of the password was right.
        let matches = known.is_some_and(|k| constant_time_eq(k.as_bytes(), password.as_bytes()));
        if !matches {
            return Err(ConnectRefusal::BadCredentials(user.to_string()));
        }
        identity_of(user, robots)
    }
}

/// Who a known user is: `robot-<n>` (n a fleet robot) or `viewer[-…]`.
pub fn identity_of(user: &str, robots: &[RobotId]) -> Result<MqttIdentity, ConnectRefusal> {
    if user == "viewer" || user.starts_with("viewer-") {
        return Ok(MqttIdentity::Viewer);
    }
    // The robots' MQTT names are their Zenoh identities' names (`robot-<n>`, canonical n).
    let Some(protocol::access::Role::Robot(robot)) = protocol::access::Role::from_username(user)
    else {
        return Err(ConnectRefusal::NoRole(user.to_string()));
    };
    if robots.contains(&robot) {
        Ok(MqttIdentity::Robot(robot))
    } else {
        Err(ConnectRefusal::NotAFleetRobot { user: user.to_string(), robot })
    }
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    let n = a.len().max(b.len());
    let mut diff = u8::from(a.len() != b.len());
    for i in 0..n {
        diff |= a.get(i).copied().unwrap_or(0) ^ b.get(i).copied().unwrap_or(0xff);
    }
    diff == 0
}

/// What an accepted publication is, for the bridge to check its payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotPublication {
    /// `robot/<n>/scan` (a [`protocol::Scan`]).
    Scan,
    /// `robot/<n>/pose` (a [`protocol::PoseEstimate`]).
    Pose,
    /// `robot/<n>/status` (a [`protocol::RobotStatus`]).
    Status,
    /// `robot/<n>/telemetry` (a [`protocol::Telemetry`]).
    Telemetry,
    /// `robot/<n>/info` (a [`protocol::NodeInfo`]).
    Info,
}

impl RobotPublication {
    /// Whether Zenoh may drop it for a congested receiver (only the latest matters), or
    /// it must wait for room (scans, statuses and announcements are never dropped).
    pub fn latest_wins(self) -> bool {
        matches!(self, Self::Pose | Self::Telemetry)
    }

    /// The short name used in logs and counters.
    pub fn name(self) -> &'static str {
        match self {
            Self::Scan => "scan",
            Self::Pose => "pose",
            Self::Status => "status",
            Self::Telemetry => "telemetry",
            Self::Info => "info",
        }
    }
}

/// Why a PUBLISH or a SUBSCRIBE filter was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TopicRefusal {
    /// A viewer publishes.
    #[error("a viewer publishes nothing")]
    ViewerPublishes,
    /// Another robot's topic.
    #[error("robot {own} may not use robot {other}'s topic")]
    OtherRobot {
        /// The publisher's own robot.
        own: RobotId,
        /// The robot the topic names.
        other: RobotId,
    },
    /// A topic of the fleet that this identity may not use this way (e.g. `control`, or
    /// a robot publishing its own `path`).
    #[error("{identity} may not {action} `{topic}`")]
    NotAllowed {
        /// Who.
        identity: MqttIdentity,
        /// `publish` or `subscribe to`.
        action: &'static str,
        /// The topic or filter.
        topic: String,
    },
    /// Not a topic of the fleet's key table, or not a valid MQTT topic or filter.
    #[error("`{0}` is not a topic of the fleet")]
    Unknown(String),
}

/// Checks a PUBLISH topic against the identity's rights.
///
/// ```
/// use deploy::mqtt::{MqttIdentity, RobotPublication, publish_rule};
/// use protocol::{RobotId, keys::KeySpace};
/// let keys = KeySpace::default();
/// let r1 = MqttIdentity::Robot(RobotId(1));
/// assert_eq!(publish_rule(&keys, r1, "robot/1/scan"), Ok(RobotPublication::Scan));
/// assert!(publish_rule(&keys, r1, "robot/0/scan").is_err());
/// assert!(publish_rule(&keys, r1, "robot/0/path").is_err());
/// assert!(publish_rule(&keys, r1, "robot/1/path").is_err());
/// assert!(publish_rule(&keys, r1, "control").is_err());
/// assert!(publish_rule(&keys, MqttIdentity::Viewer, "robot/1/scan").is_err());
/// ```
pub fn publish_rule(
    keys: &KeySpace,
    identity: MqttIdentity,
    topic: &str,
) -> Result<RobotPublication, TopicRefusal> {
    let MqttIdentity::Robot(own) = identity else { return Err(TopicRefusal::ViewerPublishes) };
    let parsed = parse_topic(keys, topic)?;
    let (robot, kind) = match parsed {
        Topic::Scan(r) => (r, RobotPublication::Scan),
        Topic::RobotPose(r) => (r, RobotPublication::Pose),
        Topic::RobotStatus(r) => (r, RobotPublication::Status),
        Topic::Telemetry(r) => (r, RobotPublication::Telemetry),
        Topic::RobotInfo(r) => (r, RobotPublication::Info),
        other => {
            if let Some(r) = other.robot()
                && r != own
            {
                return Err(TopicRefusal::OtherRobot { own, other: r });
            }
            return Err(TopicRefusal::NotAllowed {
                identity,
                action: "publish",
                topic: topic.to_string(),
            });
        }
    };
    if robot != own {
        return Err(TopicRefusal::OtherRobot { own, other: robot });
    }
    Ok(kind)
}

/// Checks a SUBSCRIBE filter and returns the Zenoh key expression it stands for.
///
/// ```
/// use deploy::mqtt::{MqttIdentity, subscribe_rule};
/// use protocol::{RobotId, keys::KeySpace};
/// let keys = KeySpace::default();
/// let r1 = MqttIdentity::Robot(RobotId(1));
/// assert_eq!(subscribe_rule(&keys, r1, "robot/1/path").as_deref(), Ok("fleet/robot/1/path"));
/// assert_eq!(subscribe_rule(&keys, r1, "control").as_deref(), Ok("fleet/control"));
/// assert!(subscribe_rule(&keys, r1, "robot/0/path").is_err());
/// assert!(subscribe_rule(&keys, r1, "robot/+/path").is_err());
/// assert!(subscribe_rule(&keys, r1, "#").is_err());
/// let v = MqttIdentity::Viewer;
/// assert_eq!(subscribe_rule(&keys, v, "robot/+/scan").as_deref(), Ok("fleet/robot/*/scan"));
/// assert_eq!(subscribe_rule(&keys, v, "robot/#").as_deref(), Ok("fleet/robot/**"));
/// assert!(subscribe_rule(&keys, v, "agent/#").is_err());
/// ```
pub fn subscribe_rule(
    keys: &KeySpace,
    identity: MqttIdentity,
    filter: &str,
) -> Result<String, TopicRefusal> {
    let not_allowed =
        || TopicRefusal::NotAllowed { identity, action: "subscribe to", topic: filter.to_string() };
    match identity {
        MqttIdentity::Robot(own) => {
            if filter.contains(['+', '#']) {
                return Err(not_allowed());
            }
            match parse_topic(keys, filter)? {
                Topic::Control => Ok(keys.key(Topic::Control)),
                Topic::RobotPath(r) if r == own => Ok(keys.key(Topic::RobotPath(r))),
                t => match t.robot() {
                    Some(r) if r != own => Err(TopicRefusal::OtherRobot { own, other: r }),
                    _ => Err(not_allowed()),
                },
            }
        }
        MqttIdentity::Viewer => {
            if !valid_filter(filter) {
                return Err(TopicRefusal::Unknown(filter.to_string()));
            }
            if filter == "control" {
                return Ok(keys.key(Topic::Control));
            }
            if filter.split_once('/').is_none_or(|(first, _)| first != "robot") {
                return Err(not_allowed());
            }
            let chunks: Vec<&str> = filter
                .split('/')
                .map(|c| match c {
                    "+" => "*",
                    "#" => "**",
                    c => c,
                })
                .collect();
            Ok(format!("{}/{}", keys.root(), chunks.join("/")))
        }
    }
}

/// The fleet topic an MQTT topic names (no wildcards, no empty levels, and no character
/// Zenoh gives a meaning to).
fn parse_topic(keys: &KeySpace, topic: &str) -> Result<Topic, TopicRefusal> {
    let unknown = || TopicRefusal::Unknown(topic.to_string());
    if topic.is_empty() || topic.contains(['+', '#', '*', '$', '?']) {
        return Err(unknown());
    }
    keys.parse(&format!("{}/{topic}", keys.root())).ok_or_else(unknown)
}

/// An MQTT filter whose wildcards stand alone in their level (`#` only last), with no
/// empty level and no character Zenoh gives a meaning to.
fn valid_filter(filter: &str) -> bool {
    let levels: Vec<&str> = filter.split('/').collect();
    let last = levels.len() - 1;
    !filter.is_empty()
        && levels.iter().enumerate().all(|(i, l)| {
            !l.is_empty()
                && !l.contains(['*', '$', '?'])
                && (*l == "+" || !l.contains('+'))
                && ((*l == "#" && i == last) || !l.contains('#'))
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The MQTT topic of a key-table topic, whatever the root (keys are written only in
    /// `protocol::keys`).
    fn topic(keys: &KeySpace, t: Topic) -> String {
        keys.key(t)[keys.root().len() + 1..].to_string()
    }

    #[test]
    fn users_refuse_unknown_roles_and_robots_outside_the_fleet() {
        let users = Users::parse("robot-7:x\ncoordinator:y\nrobot-01:z\n").unwrap();
        let robots = [RobotId(0)];
        assert!(matches!(
            users.authenticate(Some(("robot-7", "x")), &robots),
            Err(ConnectRefusal::NotAFleetRobot { .. })
        ));
        assert!(matches!(
            users.authenticate(Some(("coordinator", "y")), &robots),
            Err(ConnectRefusal::NoRole(_))
        ));
        // A non-canonical id is no robot's name.
        assert!(matches!(
            users.authenticate(Some(("robot-01", "z")), &[RobotId(1)]),
            Err(ConnectRefusal::NoRole(_))
        ));
        assert!(matches!(
            users.authenticate(Some(("robot-7", "")), &[RobotId(7)]),
            Err(ConnectRefusal::BadCredentials(_))
        ));
        assert!(matches!(
            users.authenticate(Some(("robot-7", "xx")), &[RobotId(7)]),
            Err(ConnectRefusal::BadCredentials(_))
        ));
        assert!(!format!("{users:?}").contains('x'), "{users:?}");
        assert_eq!(Users::parse("a:b:c\r\n").unwrap().password("a"), Some("b:c"));
    }

    #[test]
    fn a_robot_publishes_only_its_own_robot_topics() {
        let keys = KeySpace::new("lab").unwrap();
        let (me, r) = (MqttIdentity::Robot(RobotId(3)), RobotId(3));
        for (t, kind) in [
            (Topic::Scan(r), RobotPublication::Scan),
            (Topic::RobotPose(r), RobotPublication::Pose),
            (Topic::RobotStatus(r), RobotPublication::Status),
            (Topic::Telemetry(r), RobotPublication::Telemetry),
            (Topic::RobotInfo(r), RobotPublication::Info),
        ] {
            assert_eq!(publish_rule(&keys, me, &topic(&keys, t)), Ok(kind), "{t:?}");
        }
        for t in Topic::all(r, protocol::CameraId(0), protocol::MarkerId(0)) {
            let allowed = matches!(
                t,
                Topic::Scan(_)
                    | Topic::RobotPose(_)
                    | Topic::RobotStatus(_)
                    | Topic::Telemetry(_)
                    | Topic::RobotInfo(_)
            );
            assert_eq!(publish_rule(&keys, me, &topic(&keys, t)).is_ok(), allowed, "{t:?}");
        }
        let scan = topic(&keys, Topic::Scan(r));
        for bad in [
            scan.replace("/3/", "/03/"),
            format!("{scan}/x"),
            keys.key(Topic::Scan(r)),
            scan.replace("/3/", "/+/"),
            scan.replace("/3/", "/*/"),
            format!("{scan}?x"),
            String::new(),
        ] {
            assert!(publish_rule(&keys, me, &bad).is_err(), "{bad}");
        }
        assert_eq!(
            publish_rule(&keys, me, &topic(&keys, Topic::Scan(RobotId(4)))),
            Err(TopicRefusal::OtherRobot { own: RobotId(3), other: RobotId(4) })
        );
        assert_eq!(
            publish_rule(&keys, me, &topic(&keys, Topic::RobotPath(RobotId(0)))),
            Err(TopicRefusal::OtherRobot { own: RobotId(3), other: RobotId(0) })
        );
    }

    #[test]
    fn a_robot_subscribes_to_its_own_path_and_control_only() {
        let keys = KeySpace::default();
        let r = RobotId(1);
        let me = MqttIdentity::Robot(r);
        for t in Topic::all(r, protocol::CameraId(0), protocol::MarkerId(0)) {
            let allowed = matches!(t, Topic::RobotPath(_) | Topic::Control);
            let got = subscribe_rule(&keys, me, &topic(&keys, t));
            assert_eq!(got.is_ok(), allowed, "{t:?}");
            if allowed {
                assert_eq!(got.unwrap(), keys.key(t));
            }
        }
    }

    #[test]
    fn viewer_filters_stay_below_robot() {
        let keys = KeySpace::default();
        let v = MqttIdentity::Viewer;
        let pose = topic(&keys, Topic::RobotPose(RobotId(2)));
        let target = topic(&keys, Topic::Target(RobotId(2)));
        let map = topic(&keys, Topic::GlobalMap);
        for bad in [
            "#".to_string(),
            pose.replace("robot", "+"),
            "robot".to_string(),
            target,
            map,
            pose.replace("/2/", "//"),
            pose.replace("/2/", "/#/"),
            pose.replace("/2/pose", "/a+"),
            pose.replace("/2/pose", "/*"),
        ] {
            assert!(subscribe_rule(&keys, v, &bad).is_err(), "{bad}");
        }
        assert_eq!(subscribe_rule(&keys, v, &pose), Ok(keys.key(Topic::RobotPose(RobotId(2)))));
    }
}
