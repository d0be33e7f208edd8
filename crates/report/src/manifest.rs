//! Run manifests: what produced a result (commit, toolchain, seeds, threads, times, memory).

use std::collections::BTreeMap;
use std::process::Command;

use serde::Serialize;

pub use scenarios::reproduce::StageClock;

/// The rustc that compiled this binary (captured by the build script).
pub const RUSTC_VERSION: &str = env!("SURROGATE_RUSTC_VERSION");

/// The commit of the working tree, with `-dirty` when it has uncommitted changes;
/// `unknown` outside a git checkout.
pub fn git_commit() -> String {
    let rev = Command::new("git").args(["rev-parse", "HEAD"]).output();
    let Ok(rev) = rev else { return "unknown".into() };
    if !rev.status.success() {
        return "unknown".into();
    }
    let mut s = String::from_utf8_lossy(&rev.stdout).trim().to_string();
    let dirty = Command::new("git")
        .args(["status", "--porcelain", "--untracked-files=no"])
        .output()
        .map(|o| !o.stdout.is_empty())
        .unwrap_or(false);
    if dirty {
        s.push_str("-dirty");
    }
    s
}

/// Peak resident set size of this process in bytes (`VmHWM`), when the OS tells.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Resident set size of this process now in bytes (`VmRSS`), when the OS tells.
pub fn resident_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// The peak a run will reach when it allocates `to_come` bytes more from now: the resident
/// set now plus `to_come`, or the peak so far when that was higher (`None` when the OS does
/// not tell).
pub fn peak_estimate_bytes(to_come: u64) -> Option<u64> {
    let now = resident_bytes()?.saturating_add(to_come);
    Some(peak_rss_bytes().map_or(now, |hwm| hwm.max(now)))
}

/// The manifest written next to every result.
#[derive(Debug, Serialize)]
pub struct Manifest {
    /// Commit of the tree that ran.
    pub commit: String,
    /// rustc that compiled the binary.
    pub rustc: String,
    /// The command line.
    pub command: Vec<String>,
    /// Seeds used, by name.
    pub seeds: BTreeMap<String, u64>,
    /// Worker threads.
    pub threads: usize,
    /// Wall seconds per stage, in order.
    pub wall_s: Vec<(String, f64)>,
    /// Total wall seconds.
    pub wall_total_s: f64,
    /// Peak resident set size in bytes.
    pub peak_rss_bytes: Option<u64>,
    /// Start time (UTC, RFC 3339).
    pub started_utc: String,
}

/// The current UTC time as `YYYY-MM-DDTHH:MM:SSZ` (no external crate).
pub fn utc_now_rfc3339() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let (days, rem) = (secs / 86_400, secs % 86_400);
    let (y, m, d) = civil_from_days(days as i64);
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z", rem / 3600, rem % 3600 / 60, rem % 60)
}

/// The current UTC time as `YYYYMMDD-HHMMSS` (result folder names).
pub fn utc_stamp() -> String {
    let s = utc_now_rfc3339();
    format!("{}{}{}-{}{}{}", &s[0..4], &s[5..7], &s[8..10], &s[11..13], &s[14..16], &s[17..19])
}

// Howard Hinnant's days → civil date.
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn civil_dates() {
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(20_435), (2025, 12, 13));
        let s = utc_now_rfc3339();
        assert_eq!(s.len(), 20);
        assert!(utc_stamp().len() == 15);
    }

    #[test]
    fn clock_records_stages() {
        let mut c = StageClock::default();
        let v = c.time("a", || 3);
        assert_eq!(v, 3);
        assert_eq!(c.stages().len(), 1);
        assert!(c.total() >= 0.0);
        assert!(peak_rss_bytes().unwrap_or(1) > 0);
        assert!(RUSTC_VERSION.starts_with("rustc"));
    }
}
