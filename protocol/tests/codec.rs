//! Round trips (property-based) and hostile input: the decoder must return a typed error
//! and never panic.
#![allow(clippy::unwrap_used)]

mod common;

use proptest::collection::vec;
use proptest::prelude::*;
use protocol::codec::{
    self, AnyMessage, DecodeError, EncodeError, MAGIC, MAX_MESSAGE_BYTES, MessageKind,
};
use protocol::*;

fn f() -> impl Strategy<Value = f32> {
    // Every bit pattern, NaNs and infinities included: the codec must carry them unchanged
    // (rejecting them is the receiver's validation, not the codec's).
    any::<u32>().prop_map(f32::from_bits)
}

fn pose() -> impl Strategy<Value = Pose2> {
    (f(), f(), f()).prop_map(|(x_m, y_m, heading_rad)| Pose2 { x_m, y_m, heading_rad })
}

fn point() -> impl Strategy<Value = Point2> {
    (f(), f()).prop_map(|(x_m, y_m)| Point2 { x_m, y_m })
}

fn sample() -> impl Strategy<Value = RangeSample> {
    prop_oneof![
        any::<u16>().prop_map(RangeSample::Mm),
        Just(RangeSample::OutOfRange),
        Just(RangeSample::Fault),
    ]
}

fn scan() -> impl Strategy<Value = Scan> {
    (
        (any::<u16>(), any::<u32>(), any::<u32>()),
        any::<u64>(),
        pose(),
        f(),
        f(),
        vec((f(), vec(sample(), 0..6)), 0..40),
    )
        .prop_map(|((robot, seq, boot), micros, pose, range_min_m, range_max_m, bearings)| {
            Scan {
                robot: RobotId(robot),
                seq,
                boot,
                stamp: Timestamp { micros },
                pose,
                sensor: SensorParams { range_min_m, range_max_m },
                bearings: bearings
                    .into_iter()
                    .map(|(bearing_rad, samples)| BearingSamples { bearing_rad, samples })
                    .collect(),
            }
        })
}

fn label() -> impl Strategy<Value = EdgeLabel> {
    prop_oneof![
        (any::<u16>(), any::<u16>())
            .prop_map(|(observations, sigma_mm)| EdgeLabel::Solid { observations, sigma_mm }),
        Just(EdgeLabel::Free),
    ]
}

fn ring() -> impl Strategy<Value = MapRing> {
    // Decoding refuses rings of fewer than 3 vertices (see `rings_of_fewer_than_3_vertices_do_not_decode`).
    vec((point(), label()), 3..12).prop_map(|v| {
        let (vertices, labels) = v.into_iter().unzip();
        MapRing { vertices, labels }
    })
}

fn polygons() -> impl Strategy<Value = Vec<MapPolygon>> {
    vec((ring(), vec(ring(), 0..3)), 0..3)
        .prop_map(|v| v.into_iter().map(|(outer, holes)| MapPolygon { outer, holes }).collect())
}

fn delta_ring() -> impl Strategy<Value = map_delta::DeltaRing> {
    let piece = prop_oneof![
        any::<(u32, u32, u32)>().prop_map(|(ring, start, len)| map_delta::RingPiece::Copy {
            ring,
            start,
            len
        }),
        vec((point(), label()), 1..5).prop_map(|v| {
            let (vertices, labels) = v.into_iter().unzip();
            map_delta::RingPiece::New(Box::new(map_delta::NewRun { vertices, labels }))
        }),
    ];
    vec(piece, 1..4).prop_map(|pieces| map_delta::DeltaRing { pieces })
}

fn run_name() -> impl Strategy<Value = RunName> {
    "[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}".prop_map(|s| RunName::new(s).unwrap())
}

fn control() -> impl Strategy<Value = Control> {
    prop_oneof![
        Just(Control::Reset),
        Just(Control::Pause),
        Just(Control::Resume),
        run_name().prop_map(|name| Control::StartRun { name }),
    ]
}

fn failure() -> impl Strategy<Value = FailureReason> {
    prop_oneof![
        Just(FailureReason::Blocked),
        Just(FailureReason::Timeout),
        Just(FailureReason::Collision),
        Just(FailureReason::LowBattery),
        ".{0,20}".prop_map(FailureReason::Other),
    ]
}

fn state() -> impl Strategy<Value = RobotState> {
    prop_oneof![
        Just(RobotState::Init),
        Just(RobotState::Scanning),
        Just(RobotState::WaitingForPath),
        Just(RobotState::Following),
        Just(RobotState::Paused),
        Just(RobotState::Failed),
    ]
}

/// Any message, wrapped, via a strategy per kind.
fn any_message() -> impl Strategy<Value = AnyMessage> {
    prop_oneof![
        scan().prop_map(AnyMessage::Scan),
        (any::<u16>(), any::<u64>(), pose(), [f(), f(), f(), f(), f(), f()], 0..4u8).prop_map(
            |(r, t, pose, cov, src)| AnyMessage::PoseEstimate(PoseEstimate {
                robot: RobotId(r),
                stamp: Timestamp { micros: t },
                pose,
                covariance: PoseCovariance(cov),
                source: [
                    PoseSource::Camera,
                    PoseSource::Odometry,
                    PoseSource::Fused,
                    PoseSource::SimulatorTruth
                ][usize::from(src)],
            })
        ),
        (any::<u16>(), (any::<u32>(), any::<u32>()), any::<u64>(), pose(), polygons()).prop_map(
            |(r, (seq, boot), t, pose, polygons)| AnyMessage::LocalMap(LocalMap {
                robot: RobotId(r),
                scan_seq: seq,
                scan_boot: boot,
                stamp: Timestamp { micros: t },
                pose,
                polygons,
            })
        ),
        (any::<u64>(), any::<u64>(), polygons(), f(), f()).prop_map(
            |(version, t, polygons, area_m2, free_edge_m)| AnyMessage::GlobalMap(GlobalMap {
                origin: version.rotate_left(7),
                version,
                stamp: Timestamp { micros: t },
                polygons,
                area_m2,
                free_edge_m,
            })
        ),
        (any::<(u16, u32, u32)>(), any::<u64>(), pose(), vec(point(), 0..20), f()).prop_map(
            |((r, plan_id, plan_epoch), map_version, target, path, gain)| {
                AnyMessage::TargetAssignment(TargetAssignment {
                    robot: RobotId(r),
                    plan_id,
                    plan_epoch,
                    map_version,
                    target,
                    path,
                    expected_gain_m2: gain,
                })
            }
        ),
        (
            any::<u16>(),
            any::<u64>(),
            state(),
            f(),
            any::<Option<u32>>(),
            any::<u16>(),
            f(),
            proptest::option::of(failure())
        )
            .prop_map(|(r, t, state, battery_v, plan_id, wi, rem, failure)| {
                AnyMessage::RobotStatus(RobotStatus {
                    robot: RobotId(r),
                    stamp: Timestamp { micros: t },
                    state,
                    battery_v,
                    plan_id,
                    progress: PathProgress { waypoint_index: wi, remaining_m: rem },
                    failure,
                })
            }),
        (
            any::<u16>(),
            any::<u64>(),
            [f(), f(), f()],
            [f(), f(), f()],
            f(),
            any::<i8>(),
            any::<u32>()
        )
            .prop_map(|(r, t, w, d, v, rssi, o)| AnyMessage::Telemetry(Telemetry {
                robot: RobotId(r),
                stamp: Timestamp { micros: t },
                wheel_speed_rad_s: w,
                motor_duty: d,
                battery_v: v,
                rssi_dbm: rssi,
                loop_overruns: o,
            })),
        (any::<u16>(), any::<u16>(), any::<u64>(), pose(), [f(), f(), f(), f(), f(), f()], f())
            .prop_map(|(c, m, t, pose, cov, err)| AnyMessage::MarkerPose(MarkerPose {
                camera: CameraId(c),
                marker: MarkerId(m),
                stamp: Timestamp { micros: t },
                pose,
                covariance: PoseCovariance(cov),
                reprojection_error_px: err,
            })),
        control().prop_map(AnyMessage::Control),
        (any::<u64>(), any::<u64>(), any::<u64>(), vec(any::<u64>(), 0..4), any::<u16>(), f())
            .prop_map(|(t, done, version, counts, robot, ms)| AnyMessage::NodeStats(NodeStats {
                node: if robot % 2 == 0 {
                    NodeRole::Coordinator
                } else {
                    NodeRole::Agent(RobotId(robot))
                },
                stamp: Timestamp { micros: t },
                processed_until: Timestamp { micros: done },
                map_version: version,
                accepted: t,
                bytes_in: done,
                published: version,
                bytes_out: t ^ done,
                rejected: counts
                    .iter()
                    .zip(RejectReason::ALL)
                    .map(|(&count, reason)| RejectCount { reason, count })
                    .collect(),
                exploration: if robot % 3 == 0 {
                    ExplorationState::Running
                } else {
                    ExplorationState::Complete { free_edge_m: ms }
                },
                last_plans: vec![PlanRef { robot: RobotId(robot), plan_id: 7 }],
                decision_ms_p50: ms,
                decision_ms_p95: ms,
            })),
        (any::<u64>(), any::<u16>(), "[a-z0-9._-]{0,64}", f(), f()).prop_map(
            |(run_id, robot, world, range, radius)| AnyMessage::NodeInfo(NodeInfo {
                node: NodeRole::Robot(RobotId(robot)),
                run_id,
                world,
                sensor: SensorParams { range_min_m: 0.0, range_max_m: range },
                robot_radius_m: radius,
                map_version: run_id,
                map_area_m2: range,
                exploration: ExplorationState::Paused,
            })
        ),
        (any::<(u64, u64, u64)>(), vec((delta_ring(), vec(delta_ring(), 0..2)), 0..3), f(), f())
            .prop_map(|((version, base_version, t), polygons, area_m2, free_edge_m)| {
                AnyMessage::MapDelta(map_delta::MapDelta {
                    version,
                    base_version,
                    origin: t ^ version,
                    base_digest: t.rotate_left(3),
                    digest: t.rotate_left(5),
                    stamp: Timestamp { micros: t },
                    polygons: polygons
                        .into_iter()
                        .map(|(outer, holes)| map_delta::DeltaPolygon { outer, holes })
                        .collect(),
                    area_m2,
                    free_edge_m,
                })
            }),
        (any::<(u64, u32, u32)>(), vec(any::<u8>(), 0..64)).prop_map(
            |((id, total_len, offset), bytes)| AnyMessage::MessagePart(codec::MessagePart {
                id,
                total_len,
                offset,
                bytes
            })
        ),
    ]
}

fn encode_any(msg: &AnyMessage) -> Vec<u8> {
    codec::encode_any(msg).unwrap()
}

fn config(cases: u32) -> ProptestConfig {
    common::proptest_config(cases, 0x5eed_f1ee7)
}

proptest! {
    #![proptest_config(config(512))]

    /// decode(encode(m)) re-encodes to the same bytes (byte equality also covers NaNs).
    #[test]
    fn round_trip(msg in any_message()) {
        let bytes = encode_any(&msg);
        let back = codec::decode_any(&bytes).unwrap();
        prop_assert_eq!(encode_any(&back), bytes);
    }

    /// Every strict prefix of a valid message is rejected, never accepted or panicking.
    #[test]
    fn truncation_is_an_error(msg in any_message(), cut in any::<prop::sample::Index>()) {
        let bytes = encode_any(&msg);
        let len = cut.index(bytes.len());
        prop_assert!(codec::decode_any(&bytes[..len]).is_err());
    }

    /// Random bytes behind a valid header: an error or a message, never a panic.
    #[test]
    fn garbage_body_never_panics(kind in 0u8..15, body in vec(any::<u8>(), 0..512)) {
        let mut bytes = vec![MAGIC, PROTOCOL_VERSION, kind];
        bytes.extend(body);
        let _ = codec::decode_any(&bytes);
        let _ = codec::decode::<Scan>(&bytes);
    }

    /// Flipping any byte of a valid message never panics.
    #[test]
    fn corruption_never_panics(msg in any_message(), at in any::<prop::sample::Index>(), x in 1u8..) {
        let mut bytes = encode_any(&msg);
        let i = at.index(bytes.len());
        bytes[i] ^= x;
        let _ = codec::decode_any(&bytes);
    }
}

#[test]
fn header_errors_are_typed() {
    let good = codec::encode(&fixtures::telemetry()).unwrap();
    assert_eq!(codec::decode_any(&[]), Err(DecodeError::Truncated { len: 0 }));
    assert_eq!(codec::decode_any(&good[..2]), Err(DecodeError::Truncated { len: 2 }));

    let mut bad = good.clone();
    bad[0] = b'{';
    assert_eq!(codec::decode_any(&bad), Err(DecodeError::BadMagic { found: b'{' }));

    let mut bad = good.clone();
    bad[1] = PROTOCOL_VERSION + 1;
    assert_eq!(
        codec::decode_any(&bad),
        Err(DecodeError::UnsupportedVersion {
            found: PROTOCOL_VERSION + 1,
            supported: PROTOCOL_VERSION
        })
    );

    let mut bad = good.clone();
    bad[2] = 200;
    assert_eq!(codec::decode_any(&bad), Err(DecodeError::UnknownKind(200)));

    assert_eq!(
        codec::decode::<Scan>(&good),
        Err(DecodeError::WrongKind { expected: MessageKind::Scan, found: MessageKind::Telemetry })
    );

    let mut bad = good.clone();
    bad.push(0);
    assert!(matches!(codec::decode_any(&bad), Err(DecodeError::TrailingBytes { extra: 1, .. })));
}

#[test]
fn oversized_payload_is_rejected_before_parsing() {
    let mut huge = vec![0u8; MAX_MESSAGE_BYTES + 1];
    huge[..3].copy_from_slice(&[MAGIC, PROTOCOL_VERSION, 1]);
    assert_eq!(
        codec::decode_any(&huge),
        Err(DecodeError::Oversized { len: MAX_MESSAGE_BYTES + 1, max: MAX_MESSAGE_BYTES })
    );
}

#[test]
fn oversized_message_is_not_encoded() {
    let scan = Scan {
        bearings: vec![
            BearingSamples {
                bearing_rad: 0.0,
                samples: vec![RangeSample::Mm(60_000); 1024]
            };
            1024
        ],
        ..fixtures::scan(1, 1)
    };
    assert!(matches!(codec::encode(&scan), Err(EncodeError::Oversized { .. })));
}

#[test]
fn huge_length_prefix_does_not_allocate_or_panic() {
    // Scan header fields, then a bearing count of u32::MAX as a varint.
    let mut bytes = codec::encode(&fixtures::scan(0, 0)).unwrap();
    bytes.pop(); // drop the empty-vector length 0
    bytes.extend([0xff, 0xff, 0xff, 0xff, 0x0f]);
    assert!(matches!(codec::decode::<Scan>(&bytes), Err(DecodeError::Malformed { .. })));
}

#[test]
fn invalid_run_name_on_the_wire_is_rejected() {
    // StartRun with the name "a/b": valid postcard, invalid name.
    let bytes = [MAGIC, PROTOCOL_VERSION, 10, 3, 3, b'a', b'/', b'b'];
    let err = codec::decode::<Control>(&bytes).unwrap_err();
    assert!(matches!(err, DecodeError::Malformed { .. }), "{err}");
}

#[test]
fn errors_render_for_logs() {
    let err = codec::decode_any(&[1, 2]).unwrap_err();
    assert_eq!(err.to_string(), "payload of 2 bytes is shorter than the 3-byte header");
}

#[test]
fn announcements_with_impossible_settings_fail_their_check() {
    use protocol::check::Check;
    assert!(fixtures::node_info().check().is_ok());
    let bad: [fn(&mut NodeInfo); 6] = [
        |i| i.sensor.range_max_m = f32::NAN,
        |i| i.sensor.range_max_m = 0.01,
        |i| i.robot_radius_m = 6.0,
        |i| i.map_area_m2 = -1.0,
        |i| i.world = "a b".into(),
        |i| i.world = "x".repeat(65),
    ];
    for (k, spoil) in bad.iter().enumerate() {
        let mut info = fixtures::node_info();
        spoil(&mut info);
        assert!(info.check().is_err(), "case {k}: {info:?}");
    }
}

/// A ring of fewer than 3 vertices, a label count that differs, an empty delta ring and an
/// empty run of new vertices do not decode: a message of such pieces would decode into
/// many times its size (a 2-byte empty ring is 48 bytes in memory).
#[test]
fn rings_of_fewer_than_3_vertices_do_not_decode() {
    let mut map = fixtures::global_map();
    map.polygons[0].holes[0].vertices.truncate(2);
    map.polygons[0].holes[0].labels.truncate(2);
    let bytes = codec::encode(&map).unwrap();
    assert!(matches!(codec::decode::<GlobalMap>(&bytes), Err(DecodeError::Malformed { .. })));
    let mut unlabelled = fixtures::global_map();
    unlabelled.polygons[0].outer.labels.pop();
    let bytes = codec::encode(&unlabelled).unwrap();
    assert!(matches!(codec::decode::<GlobalMap>(&bytes), Err(DecodeError::Malformed { .. })));
    // 500 000 empty polygons in 1.5 MB: refused at the first one.
    let empty =
        GlobalMap { polygons: vec![MapPolygon::default(); 500_000], ..fixtures::global_map() };
    let bytes = codec::encode(&empty).unwrap();
    assert!(matches!(codec::decode::<GlobalMap>(&bytes), Err(DecodeError::Malformed { .. })));
    let mut delta = fixtures::map_delta();
    delta.polygons[0].holes[0].pieces.clear();
    let bytes = codec::encode(&delta).unwrap();
    assert!(codec::decode::<map_delta::MapDelta>(&bytes).is_err());
    let mut delta = fixtures::map_delta();
    delta.polygons[0].outer.pieces[1] = map_delta::RingPiece::New(Box::default());
    let bytes = codec::encode(&delta).unwrap();
    assert!(codec::decode::<map_delta::MapDelta>(&bytes).is_err());
}
