//! Tidy checks run as tests: layer rules between crates, file headers, no stubs.

#[cfg(test)]
mod tests {
    use std::collections::{BTreeMap, BTreeSet};
    use std::fs;
    use std::path::{Path, PathBuf};

    use crate::root;

    /// The workspace crates each crate may depend on (ARCHITECTURE.md, "Layer rules").
    /// `surrogate` (the CLI) is on top of everything; only the benchmark harness, a tool
    /// outside `crates/` like xtask, links it (to time the CLI's own synthesis in-process).
    fn allowed() -> BTreeMap<&'static str, &'static [&'static str]> {
        BTreeMap::from([
            ("gmdp-core", &[][..]),
            ("relations", &["gmdp-core"][..]),
            ("agc", &["gmdp-core", "relations"][..]),
            ("abstraction", &["gmdp-core", "relations"][..]),
            ("synth", &["gmdp-core"][..]),
            ("pipeline", &["gmdp-core", "relations", "abstraction", "synth"][..]),
            (
                "scenarios",
                &["gmdp-core", "relations", "agc", "abstraction", "synth", "pipeline"][..],
            ),
            (
                "report",
                &["gmdp-core", "relations", "agc", "abstraction", "synth", "pipeline", "scenarios"]
                    [..],
            ),
            (
                "surrogate",
                &[
                    "gmdp-core",
                    "relations",
                    "agc",
                    "abstraction",
                    "synth",
                    "pipeline",
                    "scenarios",
                    "report",
                ][..],
            ),
        ])
    }

    /// External crates a crate must not depend on: the libraries neither print, draw nor parse
    /// command lines, and the pipeline's errors are typed (no `anyhow`).
    fn forbidden_external() -> BTreeMap<&'static str, &'static [&'static str]> {
        let ui: &[&str] = &["clap", "indicatif", "plotters"];
        BTreeMap::from([
            ("gmdp-core", ui),
            ("relations", ui),
            ("agc", ui),
            ("abstraction", ui),
            ("synth", ui),
            ("pipeline", &["clap", "indicatif", "plotters", "anyhow"][..]),
            ("scenarios", ui),
            ("report", &["clap", "indicatif"][..]),
        ])
    }

    const WORKSPACE_CRATES: [&str; 9] = [
        "gmdp-core",
        "relations",
        "agc",
        "abstraction",
        "synth",
        "pipeline",
        "scenarios",
        "report",
        "surrogate",
    ];

    /// Names of the crates in the `[dependencies]` (and `[build-dependencies]`) tables of a
    /// manifest (dev-dependencies may cross layers for tests).
    fn all_normal_deps(manifest: &str) -> Vec<String> {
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
            if !name.is_empty() {
                deps.push(name.to_string());
            }
        }
        deps
    }

    /// The workspace crates among [`all_normal_deps`].
    fn normal_deps(manifest: &str) -> Vec<String> {
        all_normal_deps(manifest)
            .into_iter()
            .filter(|d| WORKSPACE_CRATES.contains(&d.as_str()))
            .collect()
    }

    #[test]
    fn layer_rules_hold() {
        for (krate, ok) in allowed() {
            let manifest = fs::read_to_string(root().join("crates").join(krate).join("Cargo.toml"))
                .unwrap_or_else(|e| panic!("{krate}: {e}"));
            for dep in normal_deps(&manifest) {
                assert!(ok.contains(&dep.as_str()), "layer rule broken: {krate} depends on {dep}");
            }
            for dep in all_normal_deps(&manifest) {
                let never = forbidden_external().get(krate).copied().unwrap_or(&[]);
                assert!(!never.contains(&dep.as_str()), "{krate} must not depend on {dep}");
            }
        }
        // Every crate under crates/ has a rule (a new crate cannot slip past the check).
        for e in fs::read_dir(root().join("crates")).unwrap().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            assert!(
                allowed().contains_key(name.as_str()),
                "crates/{name} has no layer rule in tidy.rs"
            );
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

    /// The top-level module of a source file of a crate (`src/a.rs`, `src/a/…` → `a`);
    /// `None` for the crate root (`lib.rs`, `main.rs`) and for files outside `src/`.
    fn top_module(src: &Path, file: &Path) -> Option<String> {
        let rel = file.strip_prefix(src).ok()?;
        let first = rel.components().next()?.as_os_str().to_string_lossy().into_owned();
        let name = first.strip_suffix(".rs").unwrap_or(&first).to_string();
        (name != "lib" && name != "main").then_some(name)
    }

    /// The names right after `prefix` in `text` (`prefix a` and `prefix {a, b::c}`).
    fn names_after(text: &str, prefix: &str) -> Vec<String> {
        let ident = |s: &str| -> String {
            s.trim_start().chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect()
        };
        let mut out = Vec::new();
        let mut rest = text;
        while let Some(i) = rest.find(prefix) {
            let before = rest[..i].chars().last();
            rest = &rest[i + prefix.len()..];
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':') {
                continue;
            }
            if let Some(group) = rest.trim_start().strip_prefix('{') {
                let mut depth = 1usize;
                let mut item = String::new();
                for c in group.chars() {
                    match c {
                        '{' => depth += 1,
                        '}' => depth -= 1,
                        _ => {}
                    }
                    if depth == 0 || (depth == 1 && c == ',') {
                        out.push(ident(&item));
                        item.clear();
                        if depth == 0 {
                            break;
                        }
                    } else if depth == 1 {
                        item.push(c);
                    } else {
                        item.push(' ');
                    }
                }
            } else {
                out.push(ident(rest));
            }
        }
        out.retain(|n| !n.is_empty());
        out
    }

    /// The edges between the top-level modules of one crate: `a → b` when a file of `a`
    /// names `crate::b` (or, in a file directly under `src/`, `super::b`; in a file one
    /// folder down, `super::super::b`). Comments are skipped; `mod tests` blocks are code.
    fn module_edges(files: &[(String, usize, String)]) -> BTreeMap<String, BTreeSet<String>> {
        let modules: BTreeSet<String> = files.iter().map(|(m, _, _)| m.clone()).collect();
        let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for (module, depth, text) in files {
            let code: String = text
                .lines()
                .map(|l| l.split("//").next().unwrap_or(""))
                .collect::<Vec<_>>()
                .join("\n");
            let mut targets = names_after(&code, "crate::");
            match depth {
                0 => targets.extend(names_after(&code, "super::")),
                1 => targets.extend(names_after(&code, "super::super::")),
                _ => {}
            }
            for t in targets {
                if &t != module && modules.contains(&t) {
                    edges.entry(module.clone()).or_default().insert(t);
                }
            }
        }
        edges
    }

    /// A cycle of the module graph, if there is one (as a path `a → b → … → a`).
    fn find_cycle(edges: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
        fn visit(
            n: &str,
            edges: &BTreeMap<String, BTreeSet<String>>,
            state: &mut BTreeMap<String, u8>,
            stack: &mut Vec<String>,
        ) -> Option<Vec<String>> {
            state.insert(n.to_string(), 1);
            stack.push(n.to_string());
            for m in edges.get(n).into_iter().flatten() {
                match state.get(m.as_str()).copied().unwrap_or(0) {
                    1 => {
                        let from = stack.iter().position(|s| s == m).unwrap_or(0);
                        let mut cycle = stack[from..].to_vec();
                        cycle.push(m.clone());
                        return Some(cycle);
                    }
                    0 => {
                        if let Some(c) = visit(m, edges, state, stack) {
                            return Some(c);
                        }
                    }
                    _ => {}
                }
            }
            stack.pop();
            state.insert(n.to_string(), 2);
            None
        }
        let mut state = BTreeMap::new();
        for n in edges.keys() {
            if state.get(n.as_str()).copied().unwrap_or(0) == 0 {
                let mut stack = Vec::new();
                if let Some(c) = visit(n, edges, &mut state, &mut stack) {
                    return Some(c);
                }
            }
        }
        None
    }

    /// The source files of a crate's `src/` as (top module, folder depth below the module,
    /// text), the crate root left out.
    fn crate_modules(krate: &str) -> Vec<(String, usize, String)> {
        let src = root().join("crates").join(krate).join("src");
        let mut files = Vec::new();
        rust_files(&src, &mut files);
        files
            .into_iter()
            .filter_map(|f| {
                let module = top_module(&src, &f)?;
                let rel = f.strip_prefix(&src).ok()?;
                let depth = rel.components().count().saturating_sub(1);
                let depth = if rel.file_name().is_some_and(|n| n == "mod.rs") {
                    depth.saturating_sub(1)
                } else {
                    depth
                };
                Some((module, depth, fs::read_to_string(&f).ok()?))
            })
            .collect()
    }

    /// The top crates (the ones that grew out of `scenarios`): their module graphs have no
    /// cycle. (That nothing imports the CLI is the manifest rule above: no crate under
    /// `crates/` may depend on `surrogate`.)
    const TOP_CRATES: [&str; 4] = ["pipeline", "scenarios", "report", "surrogate"];

    #[test]
    fn module_graphs_of_the_top_crates_have_no_cycle() {
        for krate in TOP_CRATES {
            let files = crate_modules(krate);
            assert!(!files.is_empty(), "{krate}: no modules found");
            let edges = module_edges(&files);
            if let Some(cycle) = find_cycle(&edges) {
                panic!("{krate}: module cycle {}", cycle.join(" → "));
            }
        }
    }

    #[test]
    fn module_checker_finds_edges_and_cycles() {
        let files = vec![
            ("a".to_string(), 0, "use crate::{b::X, c};\n// crate::d in a comment\n".to_string()),
            ("b".to_string(), 1, "use super::super::c::Y;\nfn f() { super::d(); }\n".to_string()),
            ("c".to_string(), 0, "use super::d;".to_string()),
            ("d".to_string(), 0, "pub fn d() {}".to_string()),
        ];
        let edges = module_edges(&files);
        let names =
            |m: &str| edges.get(m).cloned().unwrap_or_default().into_iter().collect::<Vec<_>>();
        assert_eq!(names("a"), ["b", "c"]);
        assert_eq!(names("b"), ["c"]);
        assert_eq!(names("c"), ["d"]);
        assert!(names("d").is_empty());
        assert_eq!(find_cycle(&edges), None);
        let mut cyclic = files.clone();
        cyclic[3].2 = "use crate::a::Z;".into();
        let cycle = find_cycle(&module_edges(&cyclic)).expect("a cycle");
        assert_eq!(cycle.first(), cycle.last());
        assert!(cycle.len() >= 3, "{cycle:?}");
    }

    #[test]
    fn every_library_crate_has_an_example_that_ci_runs() {
        for krate in allowed().keys().filter(|k| **k != "surrogate") {
            let dir = root().join("crates").join(krate).join("examples");
            let mut files = Vec::new();
            rust_files(&dir, &mut files);
            assert!(!files.is_empty(), "crates/{krate} has no examples/ program");
            for f in files {
                let name = f.file_stem().unwrap().to_string_lossy().into_owned();
                assert!(
                    crate::EXAMPLES.contains(&(krate, name.as_str())),
                    "{}: not run by `cargo xtask ci` (add it to EXAMPLES in xtask/src/main.rs)",
                    f.display()
                );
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
