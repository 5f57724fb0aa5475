//! Arbitrary bytes into every decoder: must return, never panic or abort. Anything that
//! decodes must re-encode to a canonical form that decodes back to itself. (postcard
//! accepts non-canonical varints, so the input bytes themselves need not come back.)
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::codec::{self, AnyMessage};

fn encode_any(msg: &AnyMessage) -> Vec<u8> {
    match msg {
        AnyMessage::Scan(m) => codec::encode(m),
        AnyMessage::PoseEstimate(m) => codec::encode(m),
        AnyMessage::LocalMap(m) => codec::encode(m),
        AnyMessage::GlobalMap(m) => codec::encode(m),
        AnyMessage::TargetAssignment(m) => codec::encode(m),
        AnyMessage::RobotStatus(m) => codec::encode(m),
        AnyMessage::Telemetry(m) => codec::encode(m),
        AnyMessage::MarkerPose(m) => codec::encode(m),
        AnyMessage::Control(m) => codec::encode(m),
    }
    .expect("a decoded message re-encodes")
}

fuzz_target!(|data: &[u8]| {
    let Ok(msg) = codec::decode_any(data) else { return };
    let canonical = encode_any(&msg);
    let again = codec::decode_any(&canonical).expect("canonical bytes decode");
    assert_eq!(encode_any(&again), canonical, "canonical encoding is not stable");
});
