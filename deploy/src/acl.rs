//! Zenoh access control from the fleet's access table ([`protocol::access`]).
//!
//! The router checks every message twice: when it comes in from a client (*ingress*: may
//! this identity send it?) and when it goes out to one (*egress*: may this identity receive
//! it?). With `default_permission: "deny"` both directions must be granted, so each identity
//! gets two sets of rules from its [`Grants`]:
//!
//! | message | ingress (it sends) | egress (it receives) |
//! |---|---|---|
//! | `put`, `delete` | `publish` | `subscribe` |
//! | `declare_subscriber` | `subscribe` | any key of the fleet |
//! | `declare_queryable` | `serve` | any key of the fleet |
//! | `query` | `query` | `serve` |
//! | `reply` | `serve` | `query` |
//! | `liveliness_token` | `tokens` | any key of the fleet |
//! | `declare_liveliness_subscriber`, `liveliness_query` | `watch` | `tokens` |
//!
//! Declarations going out carry no data, only "someone here listens on K" (a subscriber on
//! `robot/*/scan` must reach every robot, or a robot would not know that its scans are
//! wanted), so they are allowed on every key of the fleet. Data (puts, replies) and requests
//! (queries) are granted exactly. Nothing outside the fleet's root is granted at all.

use protocol::access::{Grants, Role, grants};
use protocol::keys::KeySpace;
use serde_json::{Value, json};

/// One rule: its id, messages, flow and keys (skipped when `keys` is empty, since Zenoh
/// refuses a rule without keys).
fn rule(
    rules: &mut Vec<Value>,
    ids: &mut Vec<String>,
    id: String,
    messages: &[&str],
    flow: &str,
    keys: &[String],
) {
    if keys.is_empty() {
        return;
    }
    rules.push(json!({
        "id": id,
        "messages": messages,
        "flows": [flow],
        "permission": "allow",
        "key_exprs": keys,
    }));
    ids.push(id);
}

/// The `access_control` section of the router's Zenoh configuration for these identities.
///
/// ```
/// use protocol::access::Role;
/// use protocol::keys::KeySpace;
/// use protocol::RobotId;
/// let acl = deploy::acl::access_control(&KeySpace::default(), &[Role::Robot(RobotId(1))]);
/// assert_eq!(acl["default_permission"], "deny");
/// assert_eq!(acl["subjects"][0]["usernames"][0], "robot-1");
/// ```
pub fn access_control(keys: &KeySpace, roles: &[Role]) -> Value {
    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    let fleet = vec![keys.everything()];
    for &role in roles {
        let user = role.username();
        let Grants { publish, subscribe, serve, query, tokens, watch } = grants(keys, role);
        let mut ids = Vec::new();
        let mut add = |suffix: &str, messages: &[&str], flow: &str, keys: &[String]| {
            rule(&mut rules, &mut ids, format!("{user}/{suffix}"), messages, flow, keys);
        };
        add("sends-data", &["put", "delete"], "ingress", &publish);
        add("receives-data", &["put", "delete"], "egress", &subscribe);
        add("subscribes", &["declare_subscriber"], "ingress", &subscribe);
        add("serves", &["declare_queryable", "reply"], "ingress", &serve);
        add("is-asked", &["query"], "egress", &serve);
        add("asks", &["query"], "ingress", &query);
        add("is-answered", &["reply"], "egress", &query);
        add("holds-tokens", &["liveliness_token"], "ingress", &tokens);
        add("watches", &["declare_liveliness_subscriber", "liveliness_query"], "ingress", &watch);
        add(
            "is-watched",
            &["declare_liveliness_subscriber", "liveliness_query"],
            "egress",
            &tokens,
        );
        add(
            "hears-declarations",
            &["declare_subscriber", "declare_queryable", "liveliness_token"],
            "egress",
            &fleet,
        );
        subjects.push(json!({ "id": user, "usernames": [user] }));
        policies.push(json!({ "id": user, "rules": ids, "subjects": [user] }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}
