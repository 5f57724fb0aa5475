//! Golden bytes: the exact encoding of one example of every message kind. If one of these
//! fails, the wire format changed: bump `PROTOCOL_VERSION`, then update the bytes here.
#![allow(clippy::unwrap_used)]

use protocol::{WireMessage, codec, fixtures};

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn check<M: WireMessage + PartialEq + std::fmt::Debug>(msg: &M, golden: &str) {
    let bytes = codec::encode(msg).unwrap();
    assert_eq!(hex(&bytes), golden, "wire bytes of {:?} changed", M::KIND);
    assert_eq!(&codec::decode::<M>(&bytes).unwrap(), msg);
}

#[test]
fn protocol_version_is_pinned() {
    assert_eq!(protocol::PROTOCOL_VERSION, 4);
}

#[test]
fn scan() {
    check(
        &fixtures::scan(4, 2),
        "f10401032aedbd01cec2f1050000a03f000000bf0000403f8fc2f53c0000004004000000000200a00600a306db0fc93f0200ad0600b006db0f49400200ba0600bd06e4cb96400200c70600ca06",
    );
}

#[test]
fn pose_estimate() {
    check(
        &fixtures::pose_estimate(),
        "f1040201e8070000003f0000803e000080bf17b7d138000000000000000017b7d138000000006f12833a02",
    );
}

#[test]
fn local_map() {
    check(
        &fixtures::local_map(),
        "f104030207edbd01d00f0000803f0000403f00000000010400000000000000000000004000000000000000400000c03f000000000000c03f0400030f010001050101030000003f0000003f0000003f0000803f0000803f0000003f0300020a00020a00020a",
    );
}

#[test]
fn global_map() {
    check(
        &fixtures::global_map(),
        "f1040409ef9bafcdf8acd19101b817010400000000000000000000004000000000000000400000c03f000000000000c03f0400030f010001050101030000003f0000003f0000003f0000803f0000803f0000003f0300020a00020a00020a0000384000006040",
    );
}

#[test]
fn target_assignment() {
    check(
        &fixtures::target_assignment(),
        "f10405020503090000c03f0000803f00000000020000803f0000403f0000c03f0000803f0000a03f",
    );
}

#[test]
fn robot_status() {
    check(
        &fixtures::robot_status(),
        "f1040602a01f05000038410105010000003f01040f776865656c2032207374616c6c6564",
    );
}

#[test]
fn telemetry() {
    check(
        &fixtures::telemetry(),
        "f104070288270000803f000000bf0000803e0000003f000080be0000003e00003c41c300",
    );
}

#[test]
fn marker_pose() {
    check(
        &fixtures::marker_pose(),
        "f104080011f02e0000403f0000003f0000c03fbd3786360000000000000000bd3786360000000017b7d1380000c03e",
    );
}

#[test]
fn controls() {
    let golden = ["f1040a00", "f1040a01", "f1040a02", "f1040a03096c61622d72756e5f31"];
    for (msg, golden) in fixtures::controls().iter().zip(golden) {
        check(msg, golden);
    }
}

#[test]
fn node_stats() {
    check(
        &fixtures::node_stats(),
        "f1040900d836e432097880f7021ea8460200020801000102050000904000004441",
    );
}

#[test]
fn node_info() {
    check(
        &fixtures::node_info(),
        "f1040b0202ef9bafcdf8acd191010974776f2d726f6f6d738fc2f53c000000400ad7a33d000000000000",
    );
}

#[test]
fn map_delta() {
    check(
        &fixtures::map_delta(),
        "f1040c0a09ef9bafcdf8acd19101babdf8fceb94e684a501f0d7d4d899a59bfe69a01f01030000000101020000004000000000000020400000c03f0201000105000003010101000100030000504000006040",
    );
}

#[test]
fn message_part() {
    check(&fixtures::message_part(), "f1040d09c08db70180804003010203");
}
