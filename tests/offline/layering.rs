//! The layers are crates, so the compiler already refuses an import against the arrows of
//! the graph as declared in the manifests. This test checks the manifests themselves, as
//! `cargo metadata` resolves them: every workspace crate depends only on crates of a lower
//! layer (ARCHITECTURE.md, "Layers"), and no product crate's dependency closure — normal
//! dependencies, followed through the workspace — holds the simulator and task worlds (`reblend-sim`)
//! or the research bench (`reblend-lab`).

use std::collections::{BTreeMap, BTreeSet};

/// The workspace's crates, bottom layer first; a crate may depend only on earlier rows.
const LAYERS: &[(&str, bool)] = &[
    // (package, is it part of the product)
    ("reblend-sys", true),
    ("reblend-stats", true),
    ("reblend-maths", true),
    ("reblend-lwr", true),
    ("reblend-ipc", true),
    ("reblend-config", true),
    ("reblend-rt", true),
    ("reblend-client", true),
    ("reblend-record", true),
    ("reblendd", true),
    ("reblend-cli", true),
    ("reblend-view", true),
    ("reblend-ros2", true),
    ("reblend-sim", false),
    ("reblend-lab", false),
    ("reblend-tests", false),
];

/// Workspace package → the workspace packages among its normal (not dev, not build)
/// dependencies, as the manifests declare them (`cargo metadata --no-deps`: offline, and a
/// crate outside the workspace cannot depend on one inside it, so the closure through the
/// workspace's own crates is the whole closure that matters).
fn resolved_graph() -> BTreeMap<String, BTreeSet<String>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = std::process::Command::new(&cargo)
        .args(["metadata", "--format-version", "1", "--no-deps", "--offline", "--manifest-path"])
        .arg(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml"))
        .output()
        .expect("running cargo metadata");
    assert!(out.status.success(), "cargo metadata failed: {}", String::from_utf8_lossy(&out.stderr));
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("cargo metadata's JSON");
    let packages = meta["packages"].as_array().unwrap();
    let members: BTreeSet<&str> = packages.iter().map(|p| p["name"].as_str().unwrap()).collect();
    packages
        .iter()
        .map(|p| {
            let deps = p["dependencies"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|d| d["kind"].is_null())
                .map(|d| d["name"].as_str().unwrap())
                .filter(|n| members.contains(n))
                .map(String::from)
                .collect();
            (p["name"].as_str().unwrap().to_string(), deps)
        })
        .collect()
}

fn closure(graph: &BTreeMap<String, BTreeSet<String>>, root: &str) -> BTreeSet<String> {
    let mut seen = BTreeSet::new();
    let mut todo = vec![root.to_string()];
    while let Some(p) = todo.pop() {
        for d in &graph[&p] {
            if seen.insert(d.clone()) {
                todo.push(d.clone());
            }
        }
    }
    seen
}

#[test]
fn every_crate_depends_only_on_lower_layers() {
    let graph = resolved_graph();
    let rank: BTreeMap<&str, usize> = LAYERS.iter().enumerate().map(|(i, (n, _))| (*n, i)).collect();
    let members: BTreeSet<&str> = graph.keys().map(String::as_str).collect();
    assert_eq!(members, rank.keys().copied().collect(), "LAYERS must name every workspace crate");
    let mut wrong = Vec::new();
    for (pkg, deps) in &graph {
        let Some(&r) = rank.get(pkg.as_str()) else { continue };
        for d in deps {
            if let Some(&rd) = rank.get(d.as_str())
                && rd >= r
            {
                wrong.push(format!("{pkg} → {d}"));
            }
        }
    }
    assert!(wrong.is_empty(), "dependencies against the layers: {wrong:?}");
}

#[test]
fn no_product_crate_reaches_the_simulator_or_the_research_bench() {
    let graph = resolved_graph();
    for (pkg, product) in LAYERS {
        if !product {
            continue;
        }
        let reach = closure(&graph, pkg);
        for banned in ["reblend-sim", "reblend-lab"] {
            assert!(!reach.contains(banned), "{pkg}'s dependency closure holds {banned}: {reach:?}");
        }
    }
    // The check sees what it claims to: the lab does reach the simulator.
    assert!(closure(&graph, "reblend-lab").contains("reblend-sim"));
}
