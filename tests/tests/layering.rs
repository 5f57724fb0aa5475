//! The layering of the workspace, as ARCHITECTURE.md draws it, checked on every member's
//! `Cargo.toml`: which of our crates each may depend on, and that the pure crates name no
//! I/O crate. A new dependency that breaks a layer fails here, naming the rule.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::Path;

/// Our crates, by package name, and the ones of ours each may depend on (normal and build
/// dependencies; dev-dependencies are free). `sim-fleet` is the one application that may
/// use the others: it runs agent and coordinator in process.
const ALLOWED: &[(&str, &[&str])] = &[
    ("protocol", &[]),
    ("shared-map", &[]),
    ("map-wire", &["protocol", "shared-map"]),
    ("fleet-frontier", &["shared-map"]),
    ("firmware-core", &["protocol"]),
    ("fleet-bus", &["protocol"]),
    ("fleet-viz", &["shared-map"]),
    ("agent", &["protocol", "shared-map", "map-wire", "fleet-bus"]),
    (
        "coordinator",
        &["protocol", "shared-map", "map-wire", "fleet-frontier", "fleet-bus", "fleet-viz"],
    ),
    (
        "sim-fleet",
        &[
            "protocol",
            "shared-map",
            "map-wire",
            "firmware-core",
            "fleet-viz",
            "fleet-bus",
            "agent",
            "coordinator",
            "fleet-deploy",
        ],
    ),
    ("fleet-deploy", &["protocol", "fleet-bus"]),
    ("camera-tracker", &["protocol", "shared-map", "map-wire", "fleet-bus", "fleet-viz"]),
    ("system-tests", &[]),
];

/// Crates that do I/O or keep time: the pure core (wire contract, geometry, the seam, the
/// robot logic) names none of them.
const IO_CRATES: &[&str] = &["zenoh", "tokio", "rerun", "opencv", "rumqttc", "tracing-subscriber"];
const PURE: &[&str] = &["protocol", "shared-map", "map-wire", "fleet-frontier", "firmware-core"];

/// Every workspace member: package name → (dependencies as package names, member folder).
fn members() -> BTreeMap<String, (Vec<String>, String)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let workspace: toml::Table =
        std::fs::read_to_string(root.join("Cargo.toml")).unwrap().parse().unwrap();
    // Workspace dependency key → package name (`bus = { path = "bus", package = "fleet-bus" }`).
    let aliases: BTreeMap<String, String> = workspace["workspace"]["dependencies"]
        .as_table()
        .unwrap()
        .iter()
        .map(|(key, spec)| {
            let package = spec.get("package").and_then(|p| p.as_str()).unwrap_or(key);
            (key.clone(), package.to_string())
        })
        .collect();
    let mut out = BTreeMap::new();
    for member in workspace["workspace"]["members"].as_array().unwrap() {
        let folder = member.as_str().unwrap().to_string();
        let manifest: toml::Table = std::fs::read_to_string(root.join(&folder).join("Cargo.toml"))
            .unwrap()
            .parse()
            .unwrap();
        let name = manifest["package"]["name"].as_str().unwrap().to_string();
        let mut deps = Vec::new();
        // Plain and build dependencies, also per target (`[target.'cfg(…)'.dependencies]`).
        let mut tables: Vec<&toml::Table> = vec![&manifest];
        if let Some(targets) = manifest.get("target").and_then(|t| t.as_table()) {
            tables.extend(targets.values().filter_map(|t| t.as_table()));
        }
        let sections = tables.iter().flat_map(|t| {
            ["dependencies", "build-dependencies"]
                .into_iter()
                .filter_map(|s| t.get(s).and_then(|d| d.as_table()))
        });
        for section in sections {
            for (key, spec) in section {
                let package = spec
                    .get("package")
                    .and_then(|p| p.as_str())
                    .map(String::from)
                    .or_else(|| aliases.get(key).cloned())
                    .unwrap_or_else(|| key.clone());
                deps.push(package);
            }
        }
        out.insert(name, (deps, folder));
    }
    out
}

/// What breaks the table in `members`, one line per breach.
fn breaches(members: &BTreeMap<String, (Vec<String>, String)>) -> Vec<String> {
    let ours: Vec<&str> = ALLOWED.iter().map(|(name, _)| *name).collect();
    let mut broken: Vec<String> = members
        .keys()
        .filter(|name| !ours.contains(&name.as_str()))
        .map(|name| format!("`{name}` is not in the layering table of tests/tests/layering.rs"))
        .collect();
    for (name, allowed) in ALLOWED {
        let Some((deps, folder)) = members.get(*name) else {
            broken.push(format!("no member `{name}`"));
            continue;
        };
        for dep in deps.iter().filter(|d| ours.contains(&d.as_str())) {
            if !allowed.contains(&dep.as_str()) {
                broken.push(format!("{folder}: `{name}` may not depend on `{dep}`"));
            }
        }
        if PURE.contains(name) {
            for dep in deps.iter().filter(|d| IO_CRATES.contains(&d.as_str())) {
                broken.push(format!("{folder}: `{name}` is pure and may not depend on `{dep}`"));
            }
        }
    }
    broken
}

#[test]
fn every_crate_depends_only_on_the_layers_below_it() {
    let broken = breaches(&members());
    assert!(broken.is_empty(), "layering broken:\n{}", broken.join("\n"));
}

#[test]
fn a_breach_is_named() {
    // The real manifests, with the breaches this table exists to stop.
    let mut members = members();
    members.get_mut("coordinator").unwrap().0.push("agent".into());
    members.get_mut("shared-map").unwrap().0.push("zenoh".into());
    members.insert("new-crate".into(), (vec![], "new-crate".into()));
    assert_eq!(
        breaches(&members),
        [
            "`new-crate` is not in the layering table of tests/tests/layering.rs",
            "shared-map: `shared-map` is pure and may not depend on `zenoh`",
            "coordinator: `coordinator` may not depend on `agent`",
        ]
    );
}

/// The application source folders the seam check reads (components, joined at run time:
/// written as one path they would look like key expressions to the key-literal test).
const APP_SOURCES: &[&[&str]] = &[
    &["agent", "src"],
    &["coordinator", "src"],
    &["sim-fleet", "src"],
    &["bus", "src"],
    &["viz", "src"],
    &["examples"],
];

/// `text` without its `#[cfg(test)]` items (a test module may build odd wire values on
/// purpose): each attribute and the item after it, up to its matching closing brace.
fn without_test_items(text: &str) -> String {
    let mut out = String::new();
    let mut rest = text;
    while let Some(at) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..at]);
        let after = &rest[at..];
        let Some(open) = after.find('{') else { return out };
        let mut depth = 0usize;
        let mut end = after.len();
        for (i, c) in after[open..].char_indices() {
            match c {
                '{' => depth += 1,
                '}' => {
                    depth -= 1;
                    if depth == 0 {
                        end = open + i + 1;
                        break;
                    }
                }
                _ => {}
            }
        }
        // Keep the line count, so reported line numbers stay true.
        out.extend(after[..end].chars().filter(|&c| c == '\n'));
        rest = &after[end..];
    }
    out.push_str(rest);
    out
}

/// Source lines outside the seam that touch a wire coordinate (`x_m`, `y_m` of
/// `protocol::Point2` / `Pose2`, names the geometry types do not use): a hand-written
/// wire ↔ geometry conversion. The robot side (`firmware/`) works in wire types natively
/// and converts nothing.
fn conversions_outside_the_seam(root: &Path) -> Vec<String> {
    let mut found = Vec::new();
    for parts in APP_SOURCES {
        let mut stack = vec![parts.iter().fold(root.to_path_buf(), |p, c| p.join(c))];
        while let Some(dir) = stack.pop() {
            let Ok(entries) = std::fs::read_dir(&dir) else { continue };
            for entry in entries {
                let path = entry.unwrap().path();
                if path.is_dir() {
                    stack.push(path);
                    continue;
                }
                if path.extension().is_none_or(|e| e != "rs") {
                    continue;
                }
                let code = without_test_items(&std::fs::read_to_string(&path).unwrap());
                for (i, line) in code.lines().enumerate() {
                    let words = line.split(|c: char| !(c.is_alphanumeric() || c == '_'));
                    if words.into_iter().any(|w| w == "x_m" || w == "y_m") {
                        found.push(format!("{}:{}: {}", path.display(), i + 1, line.trim()));
                    }
                }
            }
        }
    }
    found
}

#[test]
fn wire_coordinates_are_converted_only_in_map_wire() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let found = conversions_outside_the_seam(&root);
    assert!(found.is_empty(), "convert through map-wire instead:\n{}", found.join("\n"));
    // The check sees a conversion where there is one, also after a test module, and not
    // inside one.
    let dir = std::env::temp_dir().join(format!("fleet-seam-{}", std::process::id()));
    let src = dir.join("agent").join("src");
    std::fs::create_dir_all(&src).unwrap();
    std::fs::write(
        src.join("lib.rs"),
        "fn f(p: protocol::Point2) -> f64 { f64::from(p.x_m) }\n\
         #[cfg(test)]\nmod t {\n    fn g(p: P) { if true { let _ = p.y_m; } }\n}\n\
         fn h(p: protocol::Pose2) -> f64 { f64::from(p.y_m) }\n",
    )
    .unwrap();
    let found = conversions_outside_the_seam(&dir);
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(found.len(), 2, "{found:?}");
    assert!(found[0].ends_with("lib.rs:1: fn f(p: protocol::Point2) -> f64 { f64::from(p.x_m) }"));
    assert!(found[1].ends_with("lib.rs:6: fn h(p: protocol::Pose2) -> f64 { f64::from(p.y_m) }"));
}
