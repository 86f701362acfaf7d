//! `scripts/check-sizes.py`, which CI runs on the crates, catches what it claims to: a
//! function over 120 lines (a `;` inside its signature's brackets included) and a file over
//! 700 lines, tests aside.

use std::path::Path;
use std::process::Command;

fn check(tree: &Path) -> (bool, String) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/check-sizes.py");
    let o = Command::new("python3").arg(&script).arg(tree).output().expect("running python3");
    (o.status.success(), String::from_utf8_lossy(&o.stdout).into_owned())
}

fn tree(name: &str, source: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("reblend-sizes-{}-{name}", std::process::id()));
    let src = dir.join("crates/x/src");
    std::fs::create_dir_all(&src).unwrap();
    std::fs::write(src.join("lib.rs"), source).unwrap();
    dir
}

fn function(name: &str, body_lines: usize) -> String {
    format!("pub fn {name}(q: &[[f64; 2]]) -> usize {{\n{}    q.len()\n}}\n", "    let _ = 1;\n".repeat(body_lines - 3))
}

#[test]
fn a_function_of_121_lines_fails_and_one_of_120_passes() {
    let long = tree("long", &function("long", 121));
    let (ok, out) = check(&long);
    assert!(!ok && out.contains("fn long is 121 lines"), "{out}");
    let fits = tree("fits", &function("fits", 120));
    assert_eq!(check(&fits), (true, String::new()));
    for d in [long, fits] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn a_file_over_700_lines_fails_unless_the_excess_is_its_tests() {
    let many: String = (0..701).map(|i| format!("pub const C{i}: u32 = {i};\n")).collect();
    let big = tree("big", &many);
    let (ok, out) = check(&big);
    assert!(!ok && out.contains("701 lines"), "{out}");
    let half: String = many.lines().take(350).map(|l| format!("{l}\n")).collect();
    let tested = format!("{half}#[cfg(test)]\nmod tests {{\n{}}}\n", "    // a test line\n".repeat(800));
    let small = tree("tested", &tested);
    assert!(check(&small).0);
    for d in [big, small] {
        let _ = std::fs::remove_dir_all(d);
    }
}
