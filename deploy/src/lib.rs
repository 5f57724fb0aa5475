//! # fleet-deploy
//!
//! What it takes to run the fleet on a lab's network rather than on one laptop:
//!
//! * [`acl`]: Zenoh access control generated from the fleet's access table
//!   ([`protocol::access`]): every identity may do what the key table says and nothing else;
//! * [`lab`]: the lab folder (`fleet-deploy secure`): a certificate authority, the router's
//!   TLS certificate, one user and password per identity, the router's configuration and
//!   one client configuration per process.
//!
//! * [`mqtt`], [`bridge`], [`bridge_config`]: `fleet-bridge`, the robots' MQTT on the
//!   fleet's Zenoh network, with one MQTT identity per robot.
//!
//! The `fleet-deploy` binary writes that folder (`secure`) and runs the router (`router`);
//! `fleet-bridge` runs the MQTT bridge.

pub mod acl;
pub mod bridge;
pub mod bridge_config;
pub mod lab;
pub mod mqtt;
pub mod mqtt_codec;

/// Parses a list of ids: `0..4` (0 to 3), `0..=3`, `2` or `0,2,5` (sorted, no repeats).
///
/// ```
/// assert_eq!(deploy::parse_ids("0..3"), Ok(vec![0, 1, 2]));
/// assert_eq!(deploy::parse_ids("1..=2"), Ok(vec![1, 2]));
/// assert_eq!(deploy::parse_ids("5,1,5"), Ok(vec![1, 5]));
/// assert!(deploy::parse_ids("3..1").is_err());
/// assert!(deploy::parse_ids("x").is_err());
/// ```
pub fn parse_ids(text: &str) -> Result<Vec<u16>, String> {
    let number = |s: &str| {
        s.trim().parse::<u16>().map_err(|_| format!("`{s}` is not an id (a number in 0..=65535)"))
    };
    let mut ids = Vec::new();
    for part in text.split(',').filter(|p| !p.trim().is_empty()) {
        if let Some((a, b)) = part.split_once("..=") {
            let (a, b) = (number(a)?, number(b)?);
            if a > b {
                return Err(format!("`{part}` is empty: the first id is above the last"));
            }
            ids.extend(a..=b);
        } else if let Some((a, b)) = part.split_once("..") {
            let (a, b) = (number(a)?, number(b)?);
            if a >= b {
                return Err(format!("`{part}` is empty (`a..b` runs from a to b - 1)"));
            }
            ids.extend(a..b);
        } else {
            ids.push(number(part)?);
        }
    }
    if ids.is_empty() {
        return Err("no ids: give e.g. 0..4 or 0,1,2".into());
    }
    ids.sort_unstable();
    ids.dedup();
    Ok(ids)
}
