//! Tidy checks run as tests: layer rules between crates, file headers, no stubs.

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::fs;
    use std::path::{Path, PathBuf};

    use crate::root;

    /// The workspace crates each library crate may depend on (STYLE.md §1).
    fn allowed() -> BTreeMap<&'static str, &'static [&'static str]> {
        BTreeMap::from([
            ("gmdp-core", &[][..]),
            ("relations", &["gmdp-core"][..]),
            ("agc", &["gmdp-core", "relations"][..]),
            ("abstraction", &["gmdp-core", "relations"][..]),
            ("synth", &["gmdp-core"][..]),
            ("scenarios", &["gmdp-core", "relations", "agc", "abstraction", "synth"][..]),
        ])
    }

    const WORKSPACE_CRATES: [&str; 6] =
        ["gmdp-core", "relations", "agc", "abstraction", "synth", "scenarios"];

    /// Names of the workspace crates in the `[dependencies]` (and `[build-dependencies]`)
    /// tables of a manifest (dev-dependencies may cross layers for tests).
    fn normal_deps(manifest: &str) -> Vec<String> {
        let mut deps = Vec::new();
        let mut in_deps = false;
        for line in manifest.lines() {
            let t = line.trim();
            if t.starts_with('[') {
                in_deps = t == "[dependencies]" || t == "[build-dependencies]";
                continue;
            }
            if !in_deps || t.is_empty() || t.starts_with('#') {
                continue;
            }
            let name = t.split(['=', '.', ' ']).next().unwrap_or("").trim();
            if WORKSPACE_CRATES.contains(&name) {
                deps.push(name.to_string());
            }
        }
        deps
    }

    #[test]
    fn layer_rules_hold() {
        for (krate, ok) in allowed() {
            let manifest = fs::read_to_string(root().join("crates").join(krate).join("Cargo.toml"))
                .unwrap_or_else(|e| panic!("{krate}: {e}"));
            for dep in normal_deps(&manifest) {
                assert!(ok.contains(&dep.as_str()), "layer rule broken: {krate} depends on {dep}");
            }
        }
        let xtask = fs::read_to_string(root().join("xtask/Cargo.toml")).unwrap();
        assert!(normal_deps(&xtask).is_empty(), "xtask must not link workspace crates");
    }

    #[test]
    fn layer_rule_checker_catches_a_forbidden_edge() {
        let manifest = "[package]\nname = \"synth\"\n[dependencies]\nabstraction.workspace = true\n[dev-dependencies]\nrelations.workspace = true\n";
        assert_eq!(normal_deps(manifest), vec!["abstraction".to_string()]);
    }

    fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
        let Ok(entries) = fs::read_dir(dir) else { return };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                if p.file_name().is_some_and(|n| n == "target") {
                    continue;
                }
                rust_files(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }

    #[test]
    fn every_source_file_starts_with_a_module_doc() {
        let mut files = Vec::new();
        rust_files(&root().join("crates"), &mut files);
        rust_files(&root().join("xtask/src"), &mut files);
        for f in files {
            let text = fs::read_to_string(&f).unwrap();
            let first = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
            assert!(first.starts_with("//!"), "{} does not start with a //! line", f.display());
        }
    }

    #[test]
    fn no_stubs_or_ignored_tests() {
        let mut files = Vec::new();
        rust_files(&root().join("crates"), &mut files);
        let needles =
            [concat!("todo", "!("), concat!("unimplemented", "!("), concat!("#[", "ignore")];
        for f in files {
            let text = fs::read_to_string(&f).unwrap();
            for n in needles {
                assert!(!text.contains(n), "{} contains {n}", f.display());
            }
        }
    }
}
