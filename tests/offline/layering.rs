//! The library's imports run one way (ARCHITECTURE.md, "Layers"): this test reads `src/`
//! and fails on an import against the arrows or a circle between modules.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Top-level module → the top-level modules it names as `crate::X`.
fn imports() -> BTreeMap<String, BTreeSet<String>> {
    fn walk(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    walk(&src, &mut files);
    let mut deps: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for f in files {
        let rel = f.strip_prefix(&src).unwrap();
        let top = rel.iter().next().unwrap().to_string_lossy().trim_end_matches(".rs").to_string();
        if top == "lib" {
            continue;
        }
        let entry = deps.entry(top.clone()).or_default();
        for line in std::fs::read_to_string(&f).unwrap().lines() {
            let code = line.trim_start();
            if code.starts_with("//") {
                continue; // doc links are not imports
            }
            for part in code.split("crate::").skip(1) {
                let name: String = part.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
                if !name.is_empty() && name != top {
                    entry.insert(name);
                }
            }
        }
    }
    deps
}

#[test]
fn imports_follow_the_layers_and_have_no_circles() {
    let deps = imports();
    let of = |m: &str| deps.get(m).cloned().unwrap_or_default();
    let maths = ["dmp", "trajectory", "db", "metric", "blend", "model", "learn", "tasks"];
    assert!(of("sys").is_empty(), "sys (the floor) imports {:?}", of("sys"));
    assert!(of("stats").is_empty(), "stats imports {:?}", of("stats"));
    let lwr = of("lwr");
    assert!(maths.iter().all(|m| !lwr.contains(*m)) && !lwr.contains("rt"), "lwr imports {lwr:?}");
    for low in ["ipc", "config", "client", "lwr", "sys", "stats"] {
        assert!(!of(low).contains("rt"), "{low} imports rt");
    }
    // No circles: a depth-first walk never meets a module already on its path.
    fn visit(m: &str, deps: &BTreeMap<String, BTreeSet<String>>, path: &mut Vec<String>) {
        if let Some(i) = path.iter().position(|p| p == m) {
            panic!("import circle: {}", path[i..].join(" → ") + " → " + m);
        }
        path.push(m.to_string());
        for d in deps.get(m).into_iter().flatten() {
            visit(d, deps, path);
        }
        path.pop();
    }
    for m in deps.keys() {
        visit(m, &deps, &mut Vec::new());
    }
}
