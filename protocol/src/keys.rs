//! Key expressions: **the only place in fleet where key strings are written.**
//!
//! Every key starts with a deployment-chosen root (default `fleet`), so several fleets can
//! share one Zenoh network (`lab1/fleet`, `lab2/fleet`). Below the root:
//!
//! | key (below root) | payload | publisher | subscribers | reliability |
//! |---|---|---|---|---|
//! | `robot/<robot>/scan` | [`Scan`](crate::Scan) | robot (ESP32 via MQTT, or sim-fleet) | agent, coordinator (recorder) | reliable; MQTT QoS 1 |
//! | `robot/<robot>/pose` | [`PoseEstimate`](crate::PoseEstimate) | robot (fused estimate) | agent, coordinator | best effort, latest wins |
//! | `robot/<robot>/status` | [`RobotStatus`](crate::RobotStatus) | robot | agent, coordinator | reliable; MQTT QoS 1 |
//! | `robot/<robot>/telemetry` | [`Telemetry`](crate::Telemetry) | robot | viewers | best effort |
//! | `robot/<robot>/path` | [`TargetAssignment`](crate::TargetAssignment) | agent | robot | reliable, re-sent until the status acknowledges its plan id |
//! | `agent/<robot>/local_map` | [`LocalMap`](crate::LocalMap) | agent | coordinator | reliable |
//! | `agent/<robot>/target` | [`TargetAssignment`](crate::TargetAssignment) | coordinator | agent | reliable |
//! | `agent/<robot>/alive` | liveliness token (no payload) | agent | coordinator | liveliness |
//! | `map/global` | [`MapDelta`](crate::map_delta::MapDelta) on the version before, or a [`GlobalMap`](crate::GlobalMap) keyframe (either in [`MessagePart`](crate::codec::MessagePart)s when over one message); follow with [`MapFollower`](crate::map_delta::MapFollower) | coordinator (also a queryable that serves the latest keyframe, to late joiners and to receivers that lost a delta) | viewers, sim-fleet's scorer | droppable, a gap is healed by a query |
//! | `camera/<camera>/marker/<marker>` | [`MarkerPose`](crate::MarkerPose) | camera-tracker (or sim-fleet) | agent of the robot wearing the marker | best effort |
//! | `agent/<robot>/status` | [`RobotStatus`](crate::RobotStatus) with `failure` set | agent (its robot stalled: no progress on its path) | coordinator | reliable |
//! | `agent/<robot>/stats` | [`NodeStats`](crate::NodeStats) | agent | operators, tests | reliable, ~1 Hz |
//! | `coordinator/stats` | [`NodeStats`](crate::NodeStats) | coordinator (also after every decision) | sim-fleet (clock lock-step), agents, operators | reliable |
//! | `coordinator/alive` | liveliness token (no payload) | coordinator | a starting coordinator (refuses to be the second) | liveliness |
//! | `control` | [`Control`](crate::Control) | operator tools | coordinator, agents | reliable |
//! | `robot/<robot>/info` | [`NodeInfo`](crate::NodeInfo) | robot (its world, sensor and radius) | agent, coordinator | reliable, ~1 Hz |
//! | `agent/<robot>/info` | [`NodeInfo`](crate::NodeInfo) | agent (the settings it runs with) | coordinator, sim-fleet | reliable, ~1 Hz |
//! | `coordinator/info` | [`NodeInfo`](crate::NodeInfo) | coordinator (its settings and the map it holds) | sim-fleet, agents | reliable, ~1 Hz |
//!
//! `robot/…` keys are the MQTT-facing ones: the Zenoh-MQTT bridge runs with scope = root,
//! so MQTT topic `robot/3/scan` is Zenoh key `fleet/robot/3/scan`. No chunk ever contains
//! `/`, `*`, `$`, `?`, `#` or `+`, so every concrete key is also a valid MQTT topic.
//!
//! ```
//! use protocol::{keys::{KeySpace, Topic}, RobotId};
//! let keys = KeySpace::default();
//! let key = keys.key(Topic::Scan(RobotId(3)));
//! assert_eq!(key, "fleet/robot/3/scan");
//! assert_eq!(keys.parse(&key), Some(Topic::Scan(RobotId(3))));
//! assert_eq!(keys.mqtt_topic(Topic::Scan(RobotId(3))).as_deref(), Some("robot/3/scan"));
//! ```

use crate::ids::{CameraId, IdError, MarkerId, RobotId, validate_chunk};
use alloc::format;
use alloc::string::String;
use alloc::vec::Vec;

const DEFAULT_ROOT: &str = "fleet";
const ROBOT: &str = "robot";
const AGENT: &str = "agent";
const CAMERA: &str = "camera";
const MARKER: &str = "marker";
const MAP: &str = "map";
const GLOBAL: &str = "global";
const CONTROL: &str = "control";
const SCAN: &str = "scan";
const POSE: &str = "pose";
const STATUS: &str = "status";
const TELEMETRY: &str = "telemetry";
const PATH: &str = "path";
const LOCAL_MAP: &str = "local_map";
const TARGET: &str = "target";
const ALIVE: &str = "alive";
const STATS: &str = "stats";
const COORDINATOR: &str = "coordinator";
const INFO: &str = "info";
const ANY_CHUNK: &str = "*";

/// Every literal chunk used below the root; the workspace test that no key string appears
/// outside this module looks for these.
pub const CHUNKS: &[&str] = &[
    ROBOT,
    AGENT,
    CAMERA,
    MARKER,
    MAP,
    GLOBAL,
    CONTROL,
    SCAN,
    POSE,
    STATUS,
    TELEMETRY,
    PATH,
    LOCAL_MAP,
    TARGET,
    ALIVE,
    STATS,
    COORDINATOR,
    INFO,
];

/// One concrete key of the key table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    /// `robot/<robot>/scan`
    Scan(RobotId),
    /// `robot/<robot>/pose`
    RobotPose(RobotId),
    /// `robot/<robot>/status`
    RobotStatus(RobotId),
    /// `robot/<robot>/telemetry`
    Telemetry(RobotId),
    /// `robot/<robot>/path`
    RobotPath(RobotId),
    /// `agent/<robot>/local_map`
    LocalMap(RobotId),
    /// `agent/<robot>/target`
    Target(RobotId),
    /// `agent/<robot>/alive`
    AgentAlive(RobotId),
    /// `agent/<robot>/status`
    AgentStatus(RobotId),
    /// `agent/<robot>/stats`
    AgentStats(RobotId),
    /// `coordinator/stats`
    CoordinatorStats,
    /// `coordinator/alive`
    CoordinatorAlive,
    /// `map/global`
    GlobalMap,
    /// `camera/<camera>/marker/<marker>`
    MarkerPose(CameraId, MarkerId),
    /// `control`
    Control,
    /// `robot/<robot>/info`
    RobotInfo(RobotId),
    /// `agent/<robot>/info`
    AgentInfo(RobotId),
    /// `coordinator/info`
    CoordinatorInfo,
}

impl Topic {
    /// Every topic of the table for one robot, one camera and one marker (keep it whole:
    /// a topic added to the enum goes here too; the key-table test walks this list).
    pub fn all(robot: RobotId, camera: CameraId, marker: MarkerId) -> [Topic; 18] {
        [
            Topic::Scan(robot),
            Topic::RobotPose(robot),
            Topic::RobotStatus(robot),
            Topic::Telemetry(robot),
            Topic::RobotPath(robot),
            Topic::LocalMap(robot),
            Topic::Target(robot),
            Topic::AgentAlive(robot),
            Topic::AgentStatus(robot),
            Topic::AgentStats(robot),
            Topic::CoordinatorStats,
            Topic::CoordinatorAlive,
            Topic::GlobalMap,
            Topic::MarkerPose(camera, marker),
            Topic::Control,
            Topic::RobotInfo(robot),
            Topic::AgentInfo(robot),
            Topic::CoordinatorInfo,
        ]
    }

    /// The robot a per-robot topic belongs to (`None` for the fleet-wide ones).
    ///
    /// ```
    /// use protocol::{keys::Topic, RobotId};
    /// assert_eq!(Topic::RobotPath(RobotId(2)).robot(), Some(RobotId(2)));
    /// assert_eq!(Topic::Control.robot(), None);
    /// ```
    pub fn robot(&self) -> Option<RobotId> {
        match *self {
            Topic::Scan(r)
            | Topic::RobotPose(r)
            | Topic::RobotStatus(r)
            | Topic::Telemetry(r)
            | Topic::RobotPath(r)
            | Topic::LocalMap(r)
            | Topic::Target(r)
            | Topic::AgentAlive(r)
            | Topic::AgentStatus(r)
            | Topic::AgentStats(r)
            | Topic::RobotInfo(r)
            | Topic::AgentInfo(r) => Some(r),
            Topic::CoordinatorStats
            | Topic::CoordinatorAlive
            | Topic::CoordinatorInfo
            | Topic::GlobalMap
            | Topic::MarkerPose(..)
            | Topic::Control => None,
        }
    }

    /// Whether it is one topic for the whole fleet (not one of a per-robot family).
    pub fn is_fleet_wide(&self) -> bool {
        matches!(
            self,
            Topic::CoordinatorStats
                | Topic::CoordinatorAlive
                | Topic::CoordinatorInfo
                | Topic::GlobalMap
                | Topic::MarkerPose(..)
                | Topic::Control
        )
    }
}

/// A per-robot topic family, for wildcard subscriptions over all robots.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RobotTopic {
    /// `robot/*/scan`
    Scan,
    /// `robot/*/pose`
    RobotPose,
    /// `robot/*/status`
    RobotStatus,
    /// `robot/*/telemetry`
    Telemetry,
    /// `robot/*/path`
    RobotPath,
    /// `agent/*/local_map`
    LocalMap,
    /// `agent/*/target`
    Target,
    /// `agent/*/alive`
    AgentAlive,
    /// `agent/*/status`
    AgentStatus,
    /// `agent/*/stats`
    AgentStats,
    /// `robot/*/info`
    RobotInfo,
    /// `agent/*/info`
    AgentInfo,
}

impl RobotTopic {
    fn chunks(self) -> (&'static str, &'static str) {
        match self {
            Self::Scan => (ROBOT, SCAN),
            Self::RobotPose => (ROBOT, POSE),
            Self::RobotStatus => (ROBOT, STATUS),
            Self::Telemetry => (ROBOT, TELEMETRY),
            Self::RobotPath => (ROBOT, PATH),
            Self::LocalMap => (AGENT, LOCAL_MAP),
            Self::Target => (AGENT, TARGET),
            Self::AgentAlive => (AGENT, ALIVE),
            Self::AgentStatus => (AGENT, STATUS),
            Self::AgentStats => (AGENT, STATS),
            Self::RobotInfo => (ROBOT, INFO),
            Self::AgentInfo => (AGENT, INFO),
        }
    }

    const ALL: [RobotTopic; 12] = [
        Self::Scan,
        Self::RobotPose,
        Self::RobotStatus,
        Self::Telemetry,
        Self::RobotPath,
        Self::LocalMap,
        Self::Target,
        Self::AgentAlive,
        Self::AgentStatus,
        Self::AgentStats,
        Self::RobotInfo,
        Self::AgentInfo,
    ];

    /// This family's topic for one robot.
    pub(crate) fn with(self, robot: RobotId) -> Topic {
        match self {
            Self::Scan => Topic::Scan(robot),
            Self::RobotPose => Topic::RobotPose(robot),
            Self::RobotStatus => Topic::RobotStatus(robot),
            Self::Telemetry => Topic::Telemetry(robot),
            Self::RobotPath => Topic::RobotPath(robot),
            Self::LocalMap => Topic::LocalMap(robot),
            Self::Target => Topic::Target(robot),
            Self::AgentAlive => Topic::AgentAlive(robot),
            Self::AgentStatus => Topic::AgentStatus(robot),
            Self::AgentStats => Topic::AgentStats(robot),
            Self::RobotInfo => Topic::RobotInfo(robot),
            Self::AgentInfo => Topic::AgentInfo(robot),
        }
    }
}

/// The key space of one fleet deployment.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeySpace {
    root: String,
}

impl Default for KeySpace {
    fn default() -> Self {
        Self { root: String::from(DEFAULT_ROOT) }
    }
}

impl KeySpace {
    /// A key space under `root`: one or more `/`-separated chunks of `[A-Za-z0-9_.-]`.
    pub fn new(root: &str) -> Result<Self, IdError> {
        for chunk in root.split('/') {
            validate_chunk(chunk)?;
        }
        Ok(Self { root: String::from(root) })
    }

    /// The root prefix.
    pub fn root(&self) -> &str {
        &self.root
    }

    /// The key of `topic`.
    pub fn key(&self, topic: Topic) -> String {
        let root = &self.root;
        match topic {
            Topic::Scan(r) => format!("{root}/{ROBOT}/{r}/{SCAN}"),
            Topic::RobotPose(r) => format!("{root}/{ROBOT}/{r}/{POSE}"),
            Topic::RobotStatus(r) => format!("{root}/{ROBOT}/{r}/{STATUS}"),
            Topic::Telemetry(r) => format!("{root}/{ROBOT}/{r}/{TELEMETRY}"),
            Topic::RobotPath(r) => format!("{root}/{ROBOT}/{r}/{PATH}"),
            Topic::LocalMap(r) => format!("{root}/{AGENT}/{r}/{LOCAL_MAP}"),
            Topic::Target(r) => format!("{root}/{AGENT}/{r}/{TARGET}"),
            Topic::AgentAlive(r) => format!("{root}/{AGENT}/{r}/{ALIVE}"),
            Topic::AgentStatus(r) => format!("{root}/{AGENT}/{r}/{STATUS}"),
            Topic::AgentStats(r) => format!("{root}/{AGENT}/{r}/{STATS}"),
            Topic::CoordinatorStats => format!("{root}/{COORDINATOR}/{STATS}"),
            Topic::CoordinatorAlive => format!("{root}/{COORDINATOR}/{ALIVE}"),
            Topic::GlobalMap => format!("{root}/{MAP}/{GLOBAL}"),
            Topic::MarkerPose(c, m) => format!("{root}/{CAMERA}/{c}/{MARKER}/{m}"),
            Topic::Control => format!("{root}/{CONTROL}"),
            Topic::RobotInfo(r) => format!("{root}/{ROBOT}/{r}/{INFO}"),
            Topic::AgentInfo(r) => format!("{root}/{AGENT}/{r}/{INFO}"),
            Topic::CoordinatorInfo => format!("{root}/{COORDINATOR}/{INFO}"),
        }
    }

    /// Key expression matching `family` for every robot, e.g. `fleet/robot/*/scan`.
    pub fn all_robots(&self, family: RobotTopic) -> String {
        let (a, b) = family.chunks();
        format!("{}/{a}/{ANY_CHUNK}/{b}", self.root)
    }

    /// Key expression matching one marker's pose from every camera.
    pub fn marker_from_any_camera(&self, marker: MarkerId) -> String {
        format!("{}/{CAMERA}/{ANY_CHUNK}/{MARKER}/{marker}", self.root)
    }

    /// Key expression matching every marker pose one camera publishes.
    pub fn markers_of_camera(&self, camera: CameraId) -> String {
        format!("{}/{CAMERA}/{camera}/{MARKER}/{ANY_CHUNK}", self.root)
    }

    /// Key expression matching every marker pose of every camera.
    pub fn all_marker_poses(&self) -> String {
        format!("{}/{CAMERA}/{ANY_CHUNK}/{MARKER}/{ANY_CHUNK}", self.root)
    }

    /// Key expression matching everything of this fleet (for recorders).
    pub fn everything(&self) -> String {
        format!("{}/**", self.root)
    }

    /// The MQTT topic of a robot-facing key (the bridge's scope is the root), or `None` for
    /// topics that never cross the MQTT bridge.
    pub fn mqtt_topic(&self, topic: Topic) -> Option<String> {
        match topic {
            Topic::Scan(_)
            | Topic::RobotPose(_)
            | Topic::RobotStatus(_)
            | Topic::Telemetry(_)
            | Topic::RobotPath(_)
            | Topic::RobotInfo(_)
            | Topic::Control => {
                let key = self.key(topic);
                Some(String::from(&key[self.root.len() + 1..]))
            }
            _ => None,
        }
    }

    /// Which topic a concrete key is, or `None` when it is not one of ours.
    pub fn parse(&self, key: &str) -> Option<Topic> {
        let rest = key.strip_prefix(self.root.as_str())?.strip_prefix('/')?;
        let chunks: Vec<&str> = rest.split('/').collect();
        match chunks.as_slice() {
            [CONTROL] => Some(Topic::Control),
            [MAP, GLOBAL] => Some(Topic::GlobalMap),
            [COORDINATOR, STATS] => Some(Topic::CoordinatorStats),
            [COORDINATOR, ALIVE] => Some(Topic::CoordinatorAlive),
            [COORDINATOR, INFO] => Some(Topic::CoordinatorInfo),
            [CAMERA, c, MARKER, m] => {
                Some(Topic::MarkerPose(CameraId(parse_number(c)?), MarkerId(parse_number(m)?)))
            }
            [a, id, b] => {
                let robot = RobotId(parse_number(id)?);
                RobotTopic::ALL
                    .into_iter()
                    .find(|family| family.chunks() == (*a, *b))
                    .map(|family| family.with(robot))
            }
            _ => None,
        }
    }
}

/// Canonical decimal only (no sign, no leading zeros), so `parse(key(t)) == t` and every
/// id has exactly one key.
fn parse_number(chunk: &str) -> Option<u16> {
    let canonical = !chunk.is_empty()
        && chunk.bytes().all(|b| b.is_ascii_digit())
        && (chunk == "0" || !chunk.starts_with('0'));
    if canonical { chunk.parse().ok() } else { None }
}
