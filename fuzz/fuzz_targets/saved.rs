//! Fuzz target: the saved-controller loaders (model-file folders and intersection folders)
//! return a controller or an error, never panic, hang or allocate beyond the folder's size.
//!
//! The input is a small archive of the folder's files: repeated `(file index: u8, length:
//! u16 LE, bytes)`; the first byte's low bit asks for the manifest to be resealed after the
//! files are written (so that mutations reach the content checks behind the checksums).
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;

const NAMES: [&str; 8] = [
    "manifest.json",
    "header.json",
    "model.toml",
    "value_q0.f64",
    "policy_q0.u64",
    "p_initial.f64",
    "report.md",
    "value_q1.f64",
];

fn dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| std::env::temp_dir().join(format!("fuzz-saved-{}", std::process::id())))
}

fuzz_target!(|data: &[u8]| {
    let Some((&flags, mut rest)) = data.split_first() else { return };
    let dir = dir();
    let _ = std::fs::remove_dir_all(dir);
    if std::fs::create_dir_all(dir).is_err() {
        return;
    }
    while rest.len() >= 3 {
        let name = NAMES[rest[0] as usize % NAMES.len()];
        let len = u16::from_le_bytes([rest[1], rest[2]]) as usize;
        let bytes = &rest[3..(3 + len).min(rest.len())];
        let _ = std::fs::write(dir.join(name), bytes);
        rest = &rest[(3 + len).min(rest.len())..];
    }
    if flags & 1 == 1 {
        let _ = pipeline::folder::reseal(dir);
    }
    let _ = pipeline::linear::saved::load(dir);
    let _ = pipeline::SavedFolder::open(dir);
});
