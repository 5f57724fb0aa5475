//! MQTT 3.1.1 and MQTT 5 behind one packet type: the bridge handles every packet as an
//! MQTT 3.1.1 one (`rumqttc`'s v4 types) and this module turns a client's MQTT 5 packets
//! into those and the answers back. What MQTT 5 adds and the bridge does not use
//! (properties, reason strings, topic aliases, subscription options) is dropped on the way
//! in; a PUBLISH that relies on a topic alias (an empty topic) is refused.
//!
//! The version is the CONNECT's protocol level: 4 (3.1.1) or 5. The ESP32's `rust-mqtt`
//! speaks MQTT 5 only; mosquitto's clients and `rumqttc` speak either.

use bytes::BytesMut;
use rumqttc::v5::mqttbytes as m5;
use rumqttc::{ConnectReturnCode, Packet, QoS, SubscribeReasonCode};
use std::collections::VecDeque;
use std::sync::Mutex;

/// The MQTT version of one connection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Version {
    /// MQTT 3.1.1 (protocol level 4).
    V311,
    /// MQTT 5 (protocol level 5).
    V5,
}

impl Version {
    /// The version of a CONNECT's protocol level, if the bridge speaks it.
    pub fn of_level(level: u8) -> Option<Self> {
        match level {
            4 => Some(Self::V311),
            5 => Some(Self::V5),
            _ => None,
        }
    }
}

/// One connection's codec.
#[derive(Debug)]
pub struct Codec {
    version: Version,
    /// MQTT 5 answers an UNSUBSCRIBE with one reason per filter: how many each had.
    unsubscribes: Mutex<VecDeque<(u16, usize)>>,
}

impl Codec {
    /// A codec for `version`.
    pub fn new(version: Version) -> Self {
        Self { version, unsubscribes: Mutex::default() }
    }

    /// The connection's version.
    pub fn version(&self) -> Version {
        self.version
    }

    /// The next whole packet at the start of `buf` (taken out of it), `Ok(None)` until one
    /// has arrived, or why the bytes are not MQTT. Packets over `max` bytes are errors.
    pub fn read(&self, buf: &mut BytesMut, max: usize) -> Result<Option<Packet>, String> {
        match self.version {
            Version::V311 => match Packet::read(buf, max) {
                Ok(p) => Ok(Some(p)),
                Err(rumqttc::Error::InsufficientBytes(_)) => Ok(None),
                Err(e) => Err(e.to_string()),
            },
            Version::V5 => {
                // A DISCONNECT without a reason (remaining length 0) is valid MQTT 5, which
                // `rumqttc`'s reader refuses.
                if buf.len() >= 2 && buf[0] == 0xe0 && buf[1] == 0x00 {
                    let _ = buf.split_to(2);
                    return Ok(Some(Packet::Disconnect));
                }
                let limit = u32::try_from(max).unwrap_or(u32::MAX);
                match m5::v5::Packet::read(buf, Some(limit)) {
                    Ok(p) => self.read_v5(p).map(Some),
                    Err(m5::Error::InsufficientBytes(_)) => Ok(None),
                    Err(e) => Err(e.to_string()),
                }
            }
        }
    }

    /// `packet`'s bytes in the connection's version.
    pub fn write(&self, packet: &Packet) -> Result<BytesMut, String> {
        let mut out = BytesMut::with_capacity(packet.size() + 16);
        match self.version {
            Version::V311 => packet.write(&mut out, usize::MAX).map(|_| ()),
            Version::V5 => {
                let p = self.write_v5(packet)?;
                p.write(&mut out, None).map(|_| ()).map_err(|e| e.to_string())?;
                return Ok(out);
            }
        }
        .map_err(|e| e.to_string())?;
        Ok(out)
    }

    fn read_v5(&self, p: m5::v5::Packet) -> Result<Packet, String> {
        use m5::v5::Packet as P;
        Ok(match p {
            P::Connect(c, _will, login) => Packet::Connect(rumqttc::Connect {
                protocol: rumqttc::Protocol::V5,
                keep_alive: c.keep_alive,
                client_id: c.client_id,
                clean_session: c.clean_start,
                // The bridge ignores last wills (robots report through their status).
                last_will: None,
                login: login.map(|l| rumqttc::Login { username: l.username, password: l.password }),
            }),
            P::Publish(p) => {
                if p.topic.is_empty() {
                    return Err("a PUBLISH by topic alias (the bridge grants none)".into());
                }
                let topic = String::from_utf8(p.topic.to_vec())
                    .map_err(|_| "a topic that is not UTF-8".to_string())?;
                Packet::Publish(rumqttc::Publish {
                    dup: p.dup,
                    qos: qos_from_v5(p.qos),
                    retain: p.retain,
                    topic,
                    pkid: p.pkid,
                    payload: p.payload,
                })
            }
            P::PubAck(a) => Packet::PubAck(rumqttc::PubAck::new(a.pkid)),
            P::PubRec(a) => Packet::PubRec(rumqttc::PubRec::new(a.pkid)),
            P::PubRel(a) => Packet::PubRel(rumqttc::PubRel::new(a.pkid)),
            P::PubComp(a) => Packet::PubComp(rumqttc::PubComp::new(a.pkid)),
            P::Subscribe(s) => Packet::Subscribe(rumqttc::Subscribe {
                pkid: s.pkid,
                filters: s
                    .filters
                    .into_iter()
                    .map(|f| rumqttc::SubscribeFilter::new(f.path, qos_from_v5(f.qos)))
                    .collect(),
            }),
            P::Unsubscribe(u) => {
                if let Ok(mut q) = self.unsubscribes.lock() {
                    if q.len() >= 64 {
                        q.pop_front();
                    }
                    q.push_back((u.pkid, u.filters.len()));
                }
                Packet::Unsubscribe(rumqttc::Unsubscribe { pkid: u.pkid, topics: u.filters })
            }
            P::PingReq(_) => Packet::PingReq,
            P::Disconnect(_) => Packet::Disconnect,
            P::Auth(_) => return Err("AUTH (the bridge logs in by user name and password)".into()),
            P::ConnAck(_) | P::SubAck(_) | P::UnsubAck(_) | P::PingResp(_) => {
                return Err("a packet only a server sends".into());
            }
        })
    }

    fn write_v5(&self, p: &Packet) -> Result<m5::v5::Packet, String> {
        use m5::v5 as v;
        Ok(match p {
            Packet::ConnAck(a) => v::Packet::ConnAck(v::ConnAck {
                session_present: a.session_present,
                code: match a.code {
                    ConnectReturnCode::Success => v::ConnectReturnCode::Success,
                    ConnectReturnCode::RefusedProtocolVersion => {
                        v::ConnectReturnCode::UnsupportedProtocolVersion
                    }
                    ConnectReturnCode::BadClientId => {
                        v::ConnectReturnCode::ClientIdentifierNotValid
                    }
                    ConnectReturnCode::ServiceUnavailable => {
                        v::ConnectReturnCode::ServerUnavailable
                    }
                    ConnectReturnCode::BadUserNamePassword => {
                        v::ConnectReturnCode::BadUserNamePassword
                    }
                    ConnectReturnCode::NotAuthorized => v::ConnectReturnCode::NotAuthorized,
                },
                properties: None,
            }),
            Packet::Publish(p) => {
                let mut out =
                    v::Publish::new(p.topic.clone(), qos_to_v5(p.qos), p.payload.clone(), None);
                out.pkid = p.pkid;
                out.dup = p.dup;
                v::Packet::Publish(out)
            }
            Packet::PubAck(a) => v::Packet::PubAck(v::PubAck::new(a.pkid, None)),
            Packet::PubRec(a) => v::Packet::PubRec(v::PubRec::new(a.pkid, None)),
            Packet::PubComp(a) => v::Packet::PubComp(v::PubComp::new(a.pkid, None)),
            Packet::SubAck(s) => v::Packet::SubAck(v::SubAck {
                pkid: s.pkid,
                return_codes: s
                    .return_codes
                    .iter()
                    .map(|c| match c {
                        SubscribeReasonCode::Success(q) => {
                            v::SubscribeReasonCode::Success(qos_to_v5(*q))
                        }
                        SubscribeReasonCode::Failure => v::SubscribeReasonCode::NotAuthorized,
                    })
                    .collect(),
                properties: None,
            }),
            Packet::UnsubAck(u) => {
                let n = self
                    .unsubscribes
                    .lock()
                    .ok()
                    .and_then(|mut q| {
                        let i = q.iter().position(|(id, _)| *id == u.pkid)?;
                        q.remove(i).map(|(_, n)| n)
                    })
                    .unwrap_or(1);
                v::Packet::UnsubAck(v::UnsubAck {
                    pkid: u.pkid,
                    reasons: vec![v::UnsubAckReason::Success; n],
                    properties: None,
                })
            }
            Packet::PingResp => v::Packet::PingResp(v::PingResp),
            other => return Err(format!("the bridge never sends {other:?}")),
        })
    }
}

fn qos_from_v5(q: m5::QoS) -> QoS {
    match q {
        m5::QoS::AtMostOnce => QoS::AtMostOnce,
        m5::QoS::AtLeastOnce => QoS::AtLeastOnce,
        m5::QoS::ExactlyOnce => QoS::ExactlyOnce,
    }
}

fn qos_to_v5(q: QoS) -> m5::QoS {
    match q {
        QoS::AtMostOnce => m5::QoS::AtMostOnce,
        QoS::AtLeastOnce => m5::QoS::AtLeastOnce,
        QoS::ExactlyOnce => m5::QoS::ExactlyOnce,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An MQTT 5 client's packets come out as the 3.1.1 ones the bridge handles, and the
    /// answers go back as MQTT 5 (read back by `rumqttc`'s own MQTT 5 reader).
    #[test]
    fn mqtt5_packets_round_trip_through_the_311_handling() {
        use m5::v5 as v;
        let codec = Codec::new(Version::V5);
        let mut connect = v::Connect {
            keep_alive: 7,
            client_id: "r0".into(),
            clean_start: true,
            properties: None,
        };
        connect.client_id = "r0".into();
        let mut buf = BytesMut::new();
        v::Packet::Connect(connect, None, Some(v::Login::new("robot-0", "pw")))
            .write(&mut buf, None)
            .unwrap();
        let Some(Packet::Connect(c)) = codec.read(&mut buf, 1 << 20).unwrap() else { panic!() };
        assert_eq!((c.keep_alive, c.client_id.as_str()), (7, "r0"));
        assert_eq!(
            c.login.map(|l| (l.username, l.password)),
            Some(("robot-0".into(), "pw".into()))
        );
        assert!(buf.is_empty());
        // Half a packet: nothing yet.
        let keys = protocol::keys::KeySpace::default();
        let scan = keys.mqtt_topic(protocol::keys::Topic::Scan(protocol::RobotId(0))).unwrap();
        let mut p = v::Publish::new(scan.clone(), m5::QoS::AtLeastOnce, vec![1u8, 2, 3], None);
        p.pkid = 9;
        let mut whole = BytesMut::new();
        v::Packet::Publish(p).write(&mut whole, None).unwrap();
        let mut half = BytesMut::from(&whole[..whole.len() - 1]);
        assert_eq!(codec.read(&mut half, 1 << 20), Ok(None));
        let Some(Packet::Publish(p)) = codec.read(&mut whole, 1 << 20).unwrap() else { panic!() };
        assert_eq!(
            (p.topic.as_str(), p.pkid, &p.payload[..]),
            (scan.as_str(), 9, &[1u8, 2, 3][..])
        );
        // Answers, as MQTT 5.
        let mut out = codec.write(&Packet::PubAck(rumqttc::PubAck::new(9))).unwrap();
        assert!(matches!(v::Packet::read(&mut out, None), Ok(v::Packet::PubAck(a)) if a.pkid == 9));
        let refused = rumqttc::ConnAck::new(ConnectReturnCode::BadUserNamePassword, false);
        let mut out = codec.write(&Packet::ConnAck(refused)).unwrap();
        assert!(matches!(
            v::Packet::read(&mut out, None),
            Ok(v::Packet::ConnAck(a)) if a.code == v::ConnectReturnCode::BadUserNamePassword
        ));
        // A DISCONNECT without a reason.
        let mut bye = BytesMut::from(&[0xe0u8, 0x00][..]);
        assert_eq!(codec.read(&mut bye, 1 << 20), Ok(Some(Packet::Disconnect)));
        // A PUBLISH by topic alias is refused.
        let mut alias = BytesMut::new();
        let mut p = v::Publish::new("", m5::QoS::AtMostOnce, vec![1u8], None);
        p.properties = Some(v::PublishProperties { topic_alias: Some(1), ..Default::default() });
        v::Packet::Publish(p).write(&mut alias, None).unwrap();
        assert!(codec.read(&mut alias, 1 << 20).is_err());
    }
}
