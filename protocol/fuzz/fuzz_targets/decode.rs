//! Arbitrary bytes into every decoder: must return, never panic or abort. Anything that
//! decodes must re-encode to a canonical form that decodes back to itself. (postcard
//! accepts non-canonical varints, so the input bytes themselves need not come back.)
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::check::Check;
use protocol::codec::{self, AnyMessage};

fn check_any(msg: &AnyMessage) {
    // The plausibility checks must return on anything that decodes, too.
    let _checked = match msg {
        AnyMessage::Scan(m) => m.check(),
        AnyMessage::PoseEstimate(m) => m.check(),
        AnyMessage::LocalMap(m) => m.check(),
        AnyMessage::GlobalMap(m) => m.check(),
        AnyMessage::TargetAssignment(m) => m.check(),
        AnyMessage::RobotStatus(m) => m.check(),
        AnyMessage::Telemetry(m) => m.check(),
        AnyMessage::MarkerPose(m) => m.check(),
        AnyMessage::NodeStats(m) => m.check(),
        AnyMessage::Control(m) => m.check(),
        AnyMessage::NodeInfo(m) => m.check(),
        AnyMessage::MapDelta(m) => m.check(),
        AnyMessage::MessagePart(_) => Ok(()),
    };
}

fuzz_target!(|data: &[u8]| {
    // The map follower takes whatever arrives on the map key, parts included.
    let mut follower = protocol::map_delta::MapFollower::default();
    let _followed = follower.accept(data);
    let Ok(msg) = codec::decode_any(data) else { return };
    check_any(&msg);
    let canonical = codec::encode_any(&msg).expect("a decoded message re-encodes");
    let again = codec::decode_any(&canonical).expect("canonical bytes decode");
    assert_eq!(codec::encode_any(&again).ok(), Some(canonical), "canonical encoding is not stable");
});
