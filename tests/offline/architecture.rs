//! ARCHITECTURE.md is the map as it is: every repository path it names exists, and every
//! source file of the workspace's crates is named (by its path, or by its file name in the
//! row of its directory).

use std::path::{Path, PathBuf};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn map() -> String {
    std::fs::read_to_string(root().join("ARCHITECTURE.md")).expect("ARCHITECTURE.md")
}

/// The code spans of `text` that look like repository paths: a first component that is a
/// top-level entry of the repository, or a root file name.
fn named_paths(text: &str) -> Vec<String> {
    let tops: Vec<String> = std::fs::read_dir(root())
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| !n.starts_with('.') && n != "target")
        .collect();
    let mut out = Vec::new();
    for (k, span) in text.split('`').enumerate() {
        let span = span.trim();
        if k % 2 == 0 || span.contains(' ') || span.is_empty() {
            continue;
        }
        let first = span.split('/').next().unwrap();
        if tops.iter().any(|t| t == first) && (span.contains('/') || span.contains('.')) {
            out.push(span.to_string());
        }
    }
    // Markdown links to files of the repository.
    for part in text.split("](").skip(1) {
        let target = part.split([')', '#']).next().unwrap();
        if !target.contains("://") && !target.is_empty() {
            out.push(target.to_string());
        }
    }
    out
}

#[test]
fn every_path_the_map_names_exists() {
    let text = map();
    let named = named_paths(&text);
    assert!(named.len() > 50, "the map names {} paths: is the parser blind?", named.len());
    let missing: Vec<&String> = named.iter().filter(|p| !root().join(p).exists()).collect();
    assert!(missing.is_empty(), "ARCHITECTURE.md names paths that do not exist: {missing:?}");
}

#[test]
fn every_source_file_of_the_crates_is_on_the_map() {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    let text = map();
    let mut files = Vec::new();
    for krate in std::fs::read_dir(root().join("crates")).unwrap().flatten() {
        walk(&krate.path().join("src"), &mut files);
    }
    assert!(files.len() > 60, "{} source files: is the walk blind?", files.len());
    let mut unnamed = Vec::new();
    for f in files {
        let rel = f.strip_prefix(root()).unwrap().to_string_lossy().into_owned();
        let dir = f.parent().unwrap().strip_prefix(root()).unwrap().to_string_lossy().into_owned();
        let name = f.file_name().unwrap().to_string_lossy().into_owned();
        // By its path, or by its name on the line that names its directory.
        let on_dir_line = text.lines().any(|l| l.contains(&format!("`{dir}/`")) && l.contains(&format!("`{name}`")));
        if !text.contains(&format!("`{rel}`")) && !on_dir_line {
            unnamed.push(rel);
        }
    }
    assert!(unnamed.is_empty(), "source files ARCHITECTURE.md does not name: {unnamed:?}");
}

/// The documents report: the map and the benchmark report stay short enough to read (each
/// run's details live in its folder under docs/bench/runs/, each decision in its record).
#[test]
fn the_map_and_the_benchmark_report_stay_at_most_400_lines() {
    for doc in ["ARCHITECTURE.md", "BENCHMARKS.md"] {
        let n = std::fs::read_to_string(root().join(doc)).unwrap().lines().count();
        assert!(n <= 400, "{doc} has {n} lines: move detail into docs/bench/runs/ or docs/decisions/");
    }
}
