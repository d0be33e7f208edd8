//! Issue 14: no panic escapes `main`. A panic is a bug; the command line catches it and exits
//! with code 70 and one line naming the place, however many worker threads meet it.
//! `SURROGATE_TEST_PANIC` makes a command panic on purpose.

use crate::support::bin;

fn panicking(where_: &str, args: &[&str]) -> (Option<i32>, String) {
    let out = bin().env("SURROGATE_TEST_PANIC", where_).args(args).output().unwrap();
    (out.status.code(), String::from_utf8_lossy(&out.stderr).to_string())
}

#[test]
fn a_panic_is_one_line_and_exit_code_70() {
    for (where_, threads) in [("main", "1"), ("workers", "1"), ("workers", "8")] {
        let (code, stderr) =
            panicking(where_, &["--threads", threads, "check", "--scenario", "carpark2d"]);
        assert_eq!(code, Some(70), "{where_}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{where_} × {threads} threads: {stderr}");
        assert!(stderr.starts_with("surrogate: internal error: panicked at "), "{stderr}");
        // The place: the file and line of the panic.
        assert!(stderr.contains("crates/surrogate/src/lib.rs:"), "{stderr}");
        assert!(stderr.contains("injected panic"), "{stderr}");
        assert!(!stderr.contains("RUST_BACKTRACE"), "{stderr}");
    }
    // Without the variable the same command runs.
    let out = bin().args(["check", "--scenario", "carpark1d"]).output().unwrap();
    assert_ne!(out.status.code(), Some(70));
}
