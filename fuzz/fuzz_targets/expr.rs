//! Fuzz target: the expression language of contract files never panics, and whatever it
//! parses evaluates (numerically and by intervals) without panicking.
#![no_main]

use gmdp_core::Expr;
use gmdp_core::interval::Interval;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let resolve = |name: &str| match name {
        "x" => Ok(Expr::state(0)),
        "y" => Ok(Expr::state(1)),
        "eta" => Ok(Expr::hidden(0)),
        other => Err(format!("unknown variable '{other}'")),
    };
    if let Ok(e) = Expr::parse(text, &resolve) {
        let _ = e.eval(&|_| 0.5);
        let _ = e.eval_interval(&|_| Interval::new(-1.0, 2.0));
        let _ = e.canonical();
        let _ = e.to_string();
    }
});
