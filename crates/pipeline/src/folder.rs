//! Saved-controller folders as a unit (`surrogate synth --save DIR`): written whole into a
//! temporary sibling and swapped into place, sealed by a manifest, verified whole on loading.
//!
//! **Writing.** [`Staging::prepare`] runs before the synthesis: it checks that `DIR` may be
//! replaced (absent, empty, or with `--force` a folder that holds only the files of a saved
//! controller) and creates the sibling `.<name>.saving-<pid>` (which proves that the place is
//! writable before any work is done). The savers write every file into the sibling
//! ([`Staging::write`], each file flushed and synced, its size and checksum recorded), then
//! [`Staging::commit`] writes `manifest.json`, syncs the folder and puts it in place: on
//! Linux by one atomic exchange of the two folders (`renameat2(RENAME_EXCHANGE)`), then the
//! old folder (now at the sibling's name) is removed; where the exchange is not available, by
//! renaming the old folder aside, renaming the new one into place and removing the old one.
//! A kill at any moment leaves `DIR` holding either the complete old or the complete new
//! controller (with the fallback, for an instant no `DIR`, which loading refuses with a line
//! that names the folder the old controller was moved to); stale siblings are removed by the
//! next save.
//!
//! **The manifest** (`manifest.json`): the format tag [`MANIFEST_FORMAT`], the folder's own
//! format (`folder_format`), the fingerprint of the model the controller was synthesised for,
//! the grid (`lower`, `upper`, `counts`), the number of cells, and per file its size in bytes
//! and its [`checksum64`]; `self_checksum` is the checksum of the manifest's compact JSON
//! without that key. Unknown keys are ignored, so later versions may add fields.
//!
//! **Loading.** [`Verified::open`] reads and checks the manifest; [`Verified::read`] reads a
//! listed file (a regular file, of the listed size, read only after the size matched) and
//! compares its checksum; [`Verified::finish`] checks the files the loader did not read. Every
//! refusal is one line naming the file and what differs; the callers mark it as bad input.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use crate::error::{PipelineError, Result};

/// Returns a folder refusal ([`crate::InputError::Folder`]) about `$path`.
macro_rules! refuse {
    ($path:expr, $($fmt:tt)+) => {{
        let message = format!($($fmt)+);
        return Err(PipelineError::folder(&$path, message));
    }};
}
pub(crate) use refuse;

/// The manifest's file name.
pub const MANIFEST: &str = "manifest.json";

/// The manifest's format tag.
pub const MANIFEST_FORMAT: &str = "surrogate-manifest/1";

/// The largest manifest, header or model file a folder may hold (bytes).
pub const MAX_TEXT_BYTES: u64 = 64 << 20;

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

/// A streaming [`checksum64`].
#[derive(Clone, Debug)]
pub struct Checksum {
    h: u64,
    len: u64,
    carry: [u8; 8],
    n_carry: usize,
}

impl Default for Checksum {
    fn default() -> Self {
        Self { h: FNV_OFFSET, len: 0, carry: [0; 8], n_carry: 0 }
    }
}

impl Checksum {
    fn word(&mut self, w: u64) {
        self.h = (self.h ^ w).wrapping_mul(FNV_PRIME);
    }

    /// Feeds bytes.
    pub fn update(&mut self, mut bytes: &[u8]) {
        self.len += bytes.len() as u64;
        if self.n_carry > 0 {
            let take = (8 - self.n_carry).min(bytes.len());
            self.carry[self.n_carry..self.n_carry + take].copy_from_slice(&bytes[..take]);
            self.n_carry += take;
            bytes = &bytes[take..];
            if self.n_carry < 8 {
                return;
            }
            self.word(u64::from_le_bytes(self.carry));
            self.n_carry = 0;
        }
        let mut chunks = bytes.chunks_exact(8);
        for c in &mut chunks {
            self.word(u64::from_le_bytes(c.try_into().expect("8 bytes")));
        }
        let rest = chunks.remainder();
        self.carry[..rest.len()].copy_from_slice(rest);
        self.n_carry = rest.len();
    }

    /// The checksum of everything fed.
    pub fn finish(&self) -> u64 {
        let mut c = self.clone();
        if c.n_carry > 0 {
            c.carry[c.n_carry..].fill(0);
            c.word(u64::from_le_bytes(c.carry));
        }
        c.word(c.len);
        c.h
    }
}

/// The folders' checksum: FNV-1a over the little-endian 64-bit words of the bytes (the last
/// word zero-padded), then the length. A check against damage and mix-ups, not a security
/// hash.
pub fn checksum64(bytes: &[u8]) -> u64 {
    let mut c = Checksum::default();
    c.update(bytes);
    c.finish()
}

fn hex(v: u64) -> String {
    format!("{v:016x}")
}

/// Whether `name` is a file a saved controller folder may hold (so that `--force` may
/// replace the folder without destroying anything else).
fn is_controller_file(name: &str) -> bool {
    matches!(name, "header.json" | "model.toml" | "report.md" | "p_initial.f64" | MANIFEST)
        || (name.starts_with("value_q") && name.ends_with(".f64"))
        || (name.starts_with("policy_q") && name.ends_with(".u64"))
        || (name.starts_with('.') && name.ends_with(".tmp"))
}

fn sibling(dir: &Path, tag: &str) -> Result<PathBuf> {
    let name = dir
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| PipelineError::setting(dir.display().to_string(), "has no folder name"))?;
    Ok(dir.with_file_name(format!(".{name}.{tag}")))
}

/// Siblings left by interrupted saves of `dir` (`.<name>.saving-<pid>`, `.<name>.old-<pid>`).
fn stale_siblings(dir: &Path) -> Vec<PathBuf> {
    let (Some(parent), Some(name)) = (dir.parent(), dir.file_name().and_then(|n| n.to_str()))
    else {
        return Vec::new();
    };
    let parent = if parent.as_os_str().is_empty() { Path::new(".") } else { parent };
    let prefixes = [format!(".{name}.saving-"), format!(".{name}.old-")];
    let Ok(entries) = std::fs::read_dir(parent) else { return Vec::new() };
    let mut out: Vec<PathBuf> = entries
        .flatten()
        .filter_map(|e| {
            let n = e.file_name().to_str()?.to_string();
            let pid = prefixes.iter().find_map(|p| n.strip_prefix(p.as_str()))?;
            // Another live process may be saving to the same folder right now.
            let alive = pid.parse::<u32>().is_ok_and(|p| {
                p != std::process::id() && Path::new(&format!("/proc/{p}")).exists()
            });
            (!alive).then(|| parent.join(&n))
        })
        .collect();
    out.sort();
    out
}

/// A save in progress (see the module docs).
#[derive(Debug)]
pub struct Staging {
    dir: PathBuf,
    tmp: PathBuf,
    files: BTreeMap<String, (u64, u64)>,
    committed: bool,
}

impl Staging {
    /// Checks that `dir` may be replaced and creates the temporary sibling; `flag` names the
    /// option in messages. Errors are bad input (exit code 2).
    pub fn prepare(dir: &Path, flag: &str, force: bool) -> Result<Staging> {
        match std::fs::symlink_metadata(dir) {
            // A folder, or a symbolic link to one.
            Ok(_) if !dir.is_dir() => {
                return Err(PipelineError::setting(
                    format!("{flag} {}", dir.display()),
                    "exists and is not a folder".to_string(),
                ));
            }
            Ok(_) => {
                let entries = std::fs::read_dir(dir).map_err(|e| {
                    PipelineError::setting(
                        format!("{flag} {}", dir.display()),
                        format!("cannot read the folder ({e})"),
                    )
                })?;
                let names: Vec<String> = entries
                    .flatten()
                    .map(|e| e.file_name().to_string_lossy().to_string())
                    .collect();
                if !names.is_empty() && !force {
                    return Err(PipelineError::setting(
                        format!("{flag} {}", dir.display()),
                        "the folder exists and is not empty; pass --force to overwrite it"
                            .to_string(),
                    ));
                }
                if let Some(other) = names.iter().find(|n| !is_controller_file(n)) {
                    return Err(PipelineError::setting(
                        format!("{flag} {}", dir.display()),
                        format!(
                            "the folder holds '{other}', which is not part of a saved controller; refusing to replace it (choose another folder)"
                        ),
                    ));
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => {
                return Err(PipelineError::setting(
                    format!("{flag} {}", dir.display()),
                    format!("not writable ({e})"),
                ));
            }
        }
        if let Some(parent) = dir.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| {
                PipelineError::setting(
                    format!("{flag} {}", dir.display()),
                    format!(
                        "not writable: cannot create the parent folder {} ({e})",
                        parent.display()
                    ),
                )
            })?;
        }
        for stale in stale_siblings(dir) {
            let _ = std::fs::remove_dir_all(&stale);
        }
        let tmp = sibling(dir, &format!("saving-{}", std::process::id())).map_err(|e| {
            PipelineError::setting(format!("{flag} {}", dir.display()), e.to_string())
        })?;
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir(&tmp).map_err(|e| {
            PipelineError::setting(
                format!("{flag} {}", dir.display()),
                format!("not writable: cannot create {} ({e})", tmp.display()),
            )
        })?;
        // Prove that files can be written there, too.
        let probe = tmp.join(".probe.tmp");
        std::fs::write(&probe, b"probe").map_err(|e| {
            let _ = std::fs::remove_dir_all(&tmp);
            PipelineError::setting(
                format!("{flag} {}", dir.display()),
                format!("not writable ({e})"),
            )
        })?;
        let _ = std::fs::remove_file(&probe);
        Ok(Staging { dir: dir.to_path_buf(), tmp, files: BTreeMap::new(), committed: false })
    }

    /// The folder the controller ends up in.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The temporary folder being filled.
    pub fn staging_dir(&self) -> &Path {
        &self.tmp
    }

    /// Writes `name` into the staging folder (flushed, synced) and records its size and
    /// checksum for the manifest.
    pub fn write(
        &mut self,
        name: &str,
        write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
    ) -> Result<()> {
        struct Hashing<'a> {
            inner: BufWriter<File>,
            sum: &'a mut Checksum,
        }
        impl Write for Hashing<'_> {
            fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
                let n = self.inner.write(buf)?;
                self.sum.update(&buf[..n]);
                Ok(n)
            }
            fn flush(&mut self) -> std::io::Result<()> {
                self.inner.flush()
            }
        }
        let path = self.tmp.join(name);
        let file = File::create(&path)
            .map_err(|e| PipelineError::io(format!("creating {}", path.display()), &path, e))?;
        let mut sum = Checksum::default();
        let mut w = Hashing { inner: BufWriter::with_capacity(1 << 20, file), sum: &mut sum };
        write(&mut w)
            .map_err(|e| PipelineError::io(format!("writing {}", path.display()), &path, e))?;
        let file = w
            .inner
            .into_inner()
            .map_err(|e| e.into_error())
            .map_err(|e| PipelineError::io(format!("flushing {}", path.display()), &path, e))?;
        file.sync_all()
            .map_err(|e| PipelineError::io(format!("syncing {}", path.display()), &path, e))?;
        self.files.insert(name.to_string(), (sum.len, sum.finish()));
        Ok(())
    }

    /// Writes the manifest and puts the folder in place (module docs).
    pub fn commit(
        mut self,
        folder_format: &str,
        model_fingerprint: &str,
        grid: Value,
        n_cells: usize,
    ) -> Result<()> {
        let files: serde_json::Map<String, Value> = self
            .files
            .iter()
            .map(|(n, (bytes, sum))| (n.clone(), json!({ "bytes": bytes, "checksum": hex(*sum) })))
            .collect();
        let mut manifest = json!({
            "format": MANIFEST_FORMAT,
            "folder_format": folder_format,
            "model_fingerprint": model_fingerprint,
            "grid": grid,
            "n_cells": n_cells,
            "checksum": "fnv1a-64 over little-endian u64 words, then the length",
            "files": files,
        });
        let own = checksum64(serde_json::to_string(&manifest)?.as_bytes());
        manifest["self_checksum"] = json!(hex(own));
        let text = serde_json::to_string_pretty(&manifest)?;
        let path = self.tmp.join(MANIFEST);
        {
            let mut f = File::create(&path)
                .map_err(|e| PipelineError::io(format!("creating {}", path.display()), &path, e))?;
            f.write_all(text.as_bytes())
                .and_then(|()| f.write_all(b"\n"))
                .and_then(|()| f.sync_all())
                .map_err(|e| PipelineError::io(format!("writing {}", path.display()), &path, e))?;
        }
        File::open(&self.tmp).and_then(|d| d.sync_all()).ok();
        swap_into_place(&self.tmp, &self.dir)?;
        self.committed = true;
        if let Some(parent) = self.dir.parent() {
            let parent = if parent.as_os_str().is_empty() { Path::new(".") } else { parent };
            File::open(parent).and_then(|d| d.sync_all()).ok();
        }
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
    }
}

#[cfg(target_os = "linux")]
fn exchange(a: &Path, b: &Path) -> std::io::Result<()> {
    use std::ffi::CString;
    use std::os::unix::ffi::OsStrExt;
    unsafe extern "C" {
        fn renameat2(
            olddirfd: std::ffi::c_int,
            oldpath: *const std::ffi::c_char,
            newdirfd: std::ffi::c_int,
            newpath: *const std::ffi::c_char,
            flags: std::ffi::c_uint,
        ) -> std::ffi::c_int;
    }
    const AT_FDCWD: std::ffi::c_int = -100;
    const RENAME_EXCHANGE: std::ffi::c_uint = 2;
    let ca = CString::new(a.as_os_str().as_bytes()).map_err(std::io::Error::other)?;
    let cb = CString::new(b.as_os_str().as_bytes()).map_err(std::io::Error::other)?;
    // SAFETY: two valid NUL-terminated paths; renameat2 (glibc ≥ 2.28) only reads them.
    let rc = unsafe { renameat2(AT_FDCWD, ca.as_ptr(), AT_FDCWD, cb.as_ptr(), RENAME_EXCHANGE) };
    if rc == 0 { Ok(()) } else { Err(std::io::Error::last_os_error()) }
}

#[cfg(not(target_os = "linux"))]
fn exchange(_a: &Path, _b: &Path) -> std::io::Result<()> {
    Err(std::io::Error::from(std::io::ErrorKind::Unsupported))
}

/// Puts the complete folder `tmp` at `dir`, replacing what is there (module docs).
fn swap_into_place(tmp: &Path, dir: &Path) -> Result<()> {
    if std::fs::symlink_metadata(dir).is_err() {
        return std::fs::rename(tmp, dir).map_err(|e| {
            PipelineError::io(format!("renaming {} to {}", tmp.display(), dir.display()), tmp, e)
        });
    }
    if exchange(tmp, dir).is_ok() {
        // `tmp` now holds the old controller.
        let _ = std::fs::remove_dir_all(tmp);
        return Ok(());
    }
    let old = sibling(dir, &format!("old-{}", std::process::id()))?;
    let _ = std::fs::remove_dir_all(&old);
    std::fs::rename(dir, &old).map_err(|e| {
        PipelineError::io(
            format!("moving the old {} aside to {}", dir.display(), old.display()),
            dir,
            e,
        )
    })?;
    std::fs::rename(tmp, dir).map_err(|e| {
        PipelineError::io(format!("renaming {} to {}", tmp.display(), dir.display()), tmp, e)
    })?;
    let _ = std::fs::remove_dir_all(&old);
    Ok(())
}

/// Reads a whole regular file of at most `cap` bytes (refusing devices, FIFOs and folders
/// before opening them, so nothing blocks or reads forever).
pub fn read_regular(path: &Path, cap: u64) -> Result<Vec<u8>> {
    let meta = std::fs::metadata(path)
        .map_err(|e| PipelineError::io(format!("{}: missing", path.display()), path, e))?;
    if !meta.is_file() {
        refuse!(path, "{}: not a regular file", path.display());
    }
    if meta.len() > cap {
        refuse!(
            path,
            "{}: {} bytes, more than the limit of {cap} bytes",
            path.display(),
            meta.len()
        );
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    File::open(path)
        .and_then(|f| f.take(cap.saturating_add(1)).read_to_end(&mut bytes))
        .map_err(|e| PipelineError::io(format!("{}: cannot read", path.display()), path, e))?;
    if bytes.len() as u64 > cap {
        refuse!(path, "{}: more than the limit of {cap} bytes", path.display());
    }
    Ok(bytes)
}

/// A folder whose manifest has been read and checked.
#[derive(Debug)]
pub struct Verified {
    dir: PathBuf,
    /// The manifest.
    pub manifest: Value,
    files: BTreeMap<String, (u64, u64)>,
    read: std::collections::BTreeSet<String>,
}

fn missing_folder_message(dir: &Path) -> String {
    let stale: Vec<String> = stale_siblings(dir)
        .iter()
        .filter(|p| p.join(MANIFEST).is_file())
        .map(|p| p.display().to_string())
        .collect();
    match stale.first() {
        Some(s) => format!(
            "{}: no such folder; an interrupted save left a complete controller in {s} (rename it to {} to use it)",
            dir.display(),
            dir.display()
        ),
        None => format!("{}: no such folder", dir.display()),
    }
}

impl Verified {
    /// Reads `dir/manifest.json` and checks its format and self-checksum.
    pub fn open(dir: &Path) -> Result<Verified> {
        match std::fs::metadata(dir) {
            Ok(m) if m.is_dir() => {}
            Ok(_) => refuse!(dir, "{}: not a folder", dir.display()),
            Err(_) => refuse!(dir, "{}", missing_folder_message(dir)),
        }
        let path = dir.join(MANIFEST);
        if !path.exists() {
            refuse!(
                path,
                "{}: missing (the folder is incomplete, or was saved before manifests existed: save it again)",
                path.display()
            );
        }
        let bytes = read_regular(&path, MAX_TEXT_BYTES)?;
        let text = std::str::from_utf8(&bytes).map_err(|_| {
            PipelineError::folder(&path, format!("{}: not UTF-8 text", path.display()))
        })?;
        let mut manifest: Value = serde_json::from_str(text).map_err(|e| {
            PipelineError::folder(&path, format!("{}: not valid JSON ({e})", path.display()))
        })?;
        if manifest["format"].as_str() != Some(MANIFEST_FORMAT) {
            refuse!(
                path,
                "{}: format {}, expected \"{MANIFEST_FORMAT}\"",
                path.display(),
                manifest["format"]
            );
        }
        let Some(own) = manifest.as_object_mut().and_then(|o| o.remove("self_checksum")) else {
            refuse!(path, "{}: lacks self_checksum", path.display());
        };
        let expect = hex(checksum64(serde_json::to_string(&manifest)?.as_bytes()));
        if own.as_str() != Some(expect.as_str()) {
            refuse!(
                path,
                "{}: self_checksum {own} does not match its content ({expect}): the manifest was edited or damaged",
                path.display()
            );
        }
        let mut files = BTreeMap::new();
        let Some(listed) = manifest["files"].as_object() else {
            refuse!(path, "{}: files is not an object", path.display());
        };
        for (name, entry) in listed {
            if name.is_empty() || name.contains(['/', '\\']) || name == "." || name == ".." {
                refuse!(path, "{}: file name {name:?} is not a plain file name", path.display());
            }
            let bytes = entry["bytes"].as_u64();
            let sum = entry["checksum"].as_str().and_then(|s| u64::from_str_radix(s, 16).ok());
            let (Some(bytes), Some(sum)) = (bytes, sum) else {
                refuse!(path, "{}: files.{name} lacks bytes or checksum", path.display());
            };
            files.insert(name.clone(), (bytes, sum));
        }
        Ok(Verified {
            dir: dir.to_path_buf(),
            manifest,
            files,
            read: std::collections::BTreeSet::new(),
        })
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The folder's own format tag.
    pub fn folder_format(&self) -> Option<&str> {
        self.manifest["folder_format"].as_str()
    }

    /// Whether the manifest lists `name`.
    pub fn lists(&self, name: &str) -> bool {
        self.files.contains_key(name)
    }

    fn entry(&self, name: &str) -> Result<(PathBuf, u64, u64)> {
        let path = self.dir.join(name);
        let Some(&(bytes, sum)) = self.files.get(name) else {
            refuse!(path, "{}: not listed in {MANIFEST}", path.display());
        };
        let meta = std::fs::metadata(&path).map_err(|_| {
            PipelineError::folder(
                &path,
                format!("{}: missing (listed in {MANIFEST})", path.display()),
            )
        })?;
        if !meta.is_file() {
            refuse!(path, "{}: not a regular file", path.display());
        }
        if meta.len() != bytes {
            refuse!(
                path,
                "{}: {} bytes, but {MANIFEST} says {bytes} (the file was replaced, truncated or damaged)",
                path.display(),
                meta.len()
            );
        }
        Ok((path, bytes, sum))
    }

    fn compare(path: &Path, got: u64, want: u64) -> Result<()> {
        if got != want {
            refuse!(
                path,
                "{}: checksum {} differs from {MANIFEST}'s {} (the file was edited, replaced by another run's, or damaged)",
                path.display(),
                hex(got),
                hex(want)
            );
        }
        Ok(())
    }

    /// Reads a listed file whole, after checking its type and size, and compares its
    /// checksum.
    pub fn read(&mut self, name: &str) -> Result<Vec<u8>> {
        let (path, bytes, sum) = self.entry(name)?;
        let mut out = Vec::new();
        out.try_reserve_exact(bytes as usize).map_err(|_| {
            PipelineError::folder(
                &path,
                format!("{}: {bytes} bytes do not fit in memory", path.display()),
            )
        })?;
        File::open(&path)
            .and_then(|f| f.take(bytes).read_to_end(&mut out))
            .map_err(|e| PipelineError::io(format!("{}: cannot read", path.display()), &path, e))?;
        if out.len() as u64 != bytes {
            refuse!(path, "{}: shorter than {bytes} bytes while reading", path.display());
        }
        Self::compare(&path, checksum64(&out), sum)?;
        self.read.insert(name.to_string());
        Ok(out)
    }

    /// Reads a listed UTF-8 text file (at most [`MAX_TEXT_BYTES`]).
    pub fn read_text(&mut self, name: &str) -> Result<String> {
        let (path, bytes, _) = self.entry(name)?;
        if bytes > MAX_TEXT_BYTES {
            refuse!(
                path,
                "{}: {bytes} bytes, more than the limit of {MAX_TEXT_BYTES}",
                path.display()
            );
        }
        String::from_utf8(self.read(name)?).map_err(|_| {
            PipelineError::folder(&path, format!("{}: not UTF-8 text", path.display()))
        })
    }

    /// Checks the listed files that were not read (streaming their checksums).
    pub fn finish(&self) -> Result<()> {
        for name in self.files.keys().filter(|n| !self.read.contains(*n)) {
            let (path, bytes, sum) = self.entry(name)?;
            let mut f = File::open(&path).map_err(|e| {
                PipelineError::io(format!("{}: cannot read", path.display()), &path, e)
            })?;
            let mut c = Checksum::default();
            let mut buf = vec![0u8; 1 << 20];
            let mut total = 0u64;
            loop {
                let k = f.read(&mut buf).map_err(|e| {
                    PipelineError::io(format!("{}: cannot read", path.display()), &path, e)
                })?;
                if k == 0 {
                    break;
                }
                total += k as u64;
                c.update(&buf[..k]);
            }
            if total != bytes {
                refuse!(
                    path,
                    "{}: {total} bytes read, but {MANIFEST} says {bytes}",
                    path.display()
                );
            }
            Self::compare(&path, c.finish(), sum)?;
        }
        Ok(())
    }

    /// Checks that the manifest's grid is the header's and, when given, that its model
    /// fingerprint is `(fingerprint, what it is of)`.
    pub fn expect(
        &self,
        header_grid: &Value,
        n_cells: usize,
        model: Option<(&str, &str)>,
    ) -> Result<()> {
        let path = self.dir.join(MANIFEST);
        for key in ["lower", "upper", "counts"] {
            if self.manifest["grid"][key] != header_grid[key] {
                refuse!(
                    path,
                    "{}: grid.{key} {} differs from header.json's {}",
                    path.display(),
                    self.manifest["grid"][key],
                    header_grid[key]
                );
            }
        }
        if self.manifest["n_cells"].as_u64() != Some(n_cells as u64) {
            refuse!(
                path,
                "{}: n_cells {} differs from the grid's {n_cells}",
                path.display(),
                self.manifest["n_cells"]
            );
        }
        if let Some((model_fingerprint, model_what)) = model
            && self.manifest["model_fingerprint"].as_str() != Some(model_fingerprint)
        {
            refuse!(
                path,
                "{}: model fingerprint {} differs from {model_what}'s {model_fingerprint} (arrays of another model?)",
                path.display(),
                self.manifest["model_fingerprint"]
            );
        }
        Ok(())
    }
}

/// Rewrites the manifest of `dir` from the files on disk (every file it lists, with their
/// current sizes and checksums). For tools and tests that change a folder on purpose (the
/// bad-input tests craft folders whose checksums agree but whose content is wrong); the
/// loader's content checks still apply.
pub fn reseal(dir: &Path) -> Result<()> {
    let path = dir.join(MANIFEST);
    let mut manifest: Value = serde_json::from_slice(&read_regular(&path, MAX_TEXT_BYTES)?)?;
    let Some(obj) = manifest.as_object_mut() else {
        refuse!(dir, "{}: the manifest is not an object", dir.display());
    };
    obj.remove("self_checksum");
    let Some(listed) = obj.get("files").and_then(Value::as_object) else {
        refuse!(dir, "{}: files is not an object", path.display());
    };
    let names: Vec<String> = listed.keys().cloned().collect();
    let mut files = serde_json::Map::new();
    for n in names {
        let bytes = read_regular(&dir.join(&n), 1 << 40)?;
        files.insert(n, json!({ "bytes": bytes.len(), "checksum": hex(checksum64(&bytes)) }));
    }
    obj.insert("files".into(), Value::Object(files));
    let own = checksum64(serde_json::to_string(&manifest)?.as_bytes());
    manifest["self_checksum"] = json!(hex(own));
    std::fs::write(&path, serde_json::to_string_pretty(&manifest)?)
        .map_err(|e| PipelineError::io(format!("writing {}", path.display()), &path, e))?;
    Ok(())
}

/// Values read from a value array, checked: finite and in `[0, 1]`.
pub fn f64_array(path: &Path, bytes: &[u8], expected: usize) -> Result<Vec<f64>> {
    if bytes.len() as u64 != expected as u64 * 8 {
        refuse!(
            path,
            "{}: {} bytes, expected {} ({expected} values of 8 bytes)",
            path.display(),
            bytes.len(),
            expected as u64 * 8
        );
    }
    let mut out = Vec::with_capacity(expected);
    for (cell, w) in bytes.chunks_exact(8).enumerate() {
        let v = f64::from_le_bytes(w.try_into().expect("8 bytes"));
        if !(0.0..=1.0).contains(&v) {
            refuse!(path, "{}: cell {cell} holds {v}, not a probability in [0, 1]", path.display());
        }
        out.push(v);
    }
    Ok(out)
}

/// Words read from a policy array (length checked).
pub fn u64_array(path: &Path, bytes: &[u8], expected: usize) -> Result<Vec<u64>> {
    if bytes.len() as u64 != expected as u64 * 8 {
        refuse!(
            path,
            "{}: {} bytes, expected {} ({expected} words of 8 bytes)",
            path.display(),
            bytes.len(),
            expected as u64 * 8
        );
    }
    Ok(bytes.chunks_exact(8).map(|w| u64::from_le_bytes(w.try_into().expect("8 bytes"))).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_streaming_checksum_is_the_one_shot_checksum() {
        let data: Vec<u8> = (0..1000u32).map(|i| (i * 7 % 251) as u8).collect();
        for split in [0, 1, 3, 7, 8, 9, 500, 999, 1000] {
            let mut c = Checksum::default();
            c.update(&data[..split]);
            c.update(&data[split..]);
            assert_eq!(c.finish(), checksum64(&data), "split {split}");
        }
        // Padding does not hide a trailing zero byte: the length is part of the sum.
        assert_ne!(checksum64(b"abc"), checksum64(b"abc\0"));
        assert_ne!(checksum64(b""), checksum64(b"\0"));
    }

    #[test]
    fn staged_folders_replace_the_old_one_whole_and_verify() {
        let base = std::env::temp_dir().join(format!("folder-unit-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        std::fs::create_dir_all(&base).unwrap();
        let dir = base.join("ctl");
        let grid = json!({ "lower": [0.0], "upper": [1.0], "counts": [2] });
        for (round, payload) in [b"first".as_slice(), b"second, longer"].iter().enumerate() {
            let mut s = Staging::prepare(&dir, "--save", round > 0).unwrap();
            assert!(s.staging_dir().is_dir());
            s.write("header.json", |w| w.write_all(b"{}")).unwrap();
            s.write("value_q0.f64", |w| w.write_all(payload)).unwrap();
            s.commit("test/1", "fp", grid.clone(), 2).unwrap();
            let mut v = Verified::open(&dir).unwrap();
            assert_eq!(v.read("value_q0.f64").unwrap(), *payload);
            v.finish().unwrap();
            v.expect(&grid, 2, Some(("fp", "the model"))).unwrap();
            assert!(v.expect(&grid, 2, Some(("other", "the model"))).is_err());
            assert!(v.expect(&grid, 3, None).is_err());
        }
        // Nothing is left beside the folder.
        let names: Vec<String> = std::fs::read_dir(&base)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
            .collect();
        assert_eq!(names, vec!["ctl".to_string()]);
        // A changed file is named with what differs.
        std::fs::write(dir.join("value_q0.f64"), b"second, LONGER").unwrap();
        let mut v = Verified::open(&dir).unwrap();
        let e = v.read("value_q0.f64").unwrap_err().to_string();
        assert!(e.contains("value_q0.f64: checksum"), "{e}");
        std::fs::write(dir.join("value_q0.f64"), b"short").unwrap();
        let e = Verified::open(&dir).unwrap().finish().unwrap_err().to_string();
        assert!(e.contains("5 bytes, but manifest.json says 14"), "{e}");
        reseal(&dir).unwrap();
        Verified::open(&dir).unwrap().finish().unwrap();
        // An edited manifest is caught by its own checksum.
        let text = std::fs::read_to_string(dir.join(MANIFEST)).unwrap();
        std::fs::write(dir.join(MANIFEST), text.replace("\"fp\"", "\"fq\"")).unwrap();
        let e = Verified::open(&dir).unwrap_err().to_string();
        assert!(e.contains("self_checksum"), "{e}");
        // --force never replaces a folder with foreign files; an unwritable place is refused.
        std::fs::write(dir.join("notes.txt"), b"mine").unwrap();
        let e = Staging::prepare(&dir, "--save", true).unwrap_err().to_string();
        assert!(e.contains("'notes.txt'"), "{e}");
        let e = Staging::prepare(&dir.join("notes.txt").join("x"), "--save", true).unwrap_err();
        assert!(e.to_string().contains("--save"), "{e}");
        // A missing folder is named.
        let e = Verified::open(&base.join("nothing")).unwrap_err().to_string();
        assert!(e.contains("no such folder"), "{e}");
        std::fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn arrays_are_checked_for_range_and_length() {
        let p = Path::new("v.f64");
        let mut bytes: Vec<u8> = [0.5f64, 1.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(f64_array(p, &bytes, 2).unwrap(), vec![0.5, 1.0]);
        assert!(f64_array(p, &bytes, 3).unwrap_err().to_string().contains("expected 24"));
        bytes[8..].copy_from_slice(&7.5f64.to_le_bytes());
        assert!(f64_array(p, &bytes, 2).unwrap_err().to_string().contains("cell 1 holds 7.5"));
        bytes[8..].copy_from_slice(&f64::NAN.to_le_bytes());
        assert!(f64_array(p, &bytes, 2).unwrap_err().to_string().contains("NaN"));
    }
}
