//! Whole-file writes and reads of controller files and checkpoints (needs `std`): the one
//! atomic writer and the one bounded reader that both bindings use.
//!
//! [`write_atomic`] writes a temporary file beside the target, fsyncs it, renames it over
//! the target and fsyncs the folder, so that a crash at any moment leaves either the old
//! file or the new one, never a partial or empty one. The temporary's name is unique per
//! write (see [`temporary_name`]), so any number of writers of one path, in one process or
//! several, never share one; the last rename wins. A crash leaves at most a stray
//! temporary, which readers never open (they read the target's exact path) and
//! [`clean_stale_temporaries`] removes once its writer is gone.
//!
//! [`read_bounded`] reads a regular file of at most `max_bytes`, refusing devices, fifos,
//! folders and larger files before it reads, and allocating fallibly.

use std::{
    collections::hash_map::RandomState,
    ffi::OsStr,
    fs::{self, File, OpenOptions},
    hash::{BuildHasher, Hasher},
    io::{self, Read, Write},
    path::{Path, PathBuf},
    sync::atomic::{AtomicU64, Ordering},
    time::{SystemTime, UNIX_EPOCH},
};

/// What follows `.<name>` in every temporary's name: `.<name>.hm-tmp.<pid>.<tid>.<n>.<rand>`.
pub const TEMPORARY_MARKER: &str = ".hm-tmp.";

/// Bytes read (and reserved) at a time once a file is larger than its `stat` said.
const CHUNK: usize = 64 * 1024;

/// Writes started by this process: the `<n>` of temporary names.
static WRITES: AtomicU64 = AtomicU64::new(0);
/// Threads that have written: the `<tid>` of temporary names.
static THREADS: AtomicU64 = AtomicU64::new(0);

std::thread_local! {
    static THREAD: u64 = THREADS.fetch_add(1, Ordering::Relaxed);
}

fn invalid(kind: io::ErrorKind, msg: String) -> io::Error {
    io::Error::new(kind, msg)
}

/// What a file type is, for errors.
fn type_name(t: fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a fifo";
        }
        if t.is_char_device() || t.is_block_device() {
            return "a device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() {
        "a directory"
    } else if t.is_symlink() {
        "a symbolic link"
    } else {
        "not a regular file"
    }
}

fn name_and_dir(path: &Path) -> io::Result<(&OsStr, &Path)> {
    let name = path.file_name().ok_or_else(|| {
        invalid(
            io::ErrorKind::InvalidInput,
            "the path has no file name: give the path of a file, e.g. dir/w.hmw".into(),
        )
    })?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    Ok((name, dir))
}

/// The name of the temporary of one write of `.../<name>`:
/// `.<name>.hm-tmp.<pid>.<tid>.<n>.<rand>`, with this process's id, a per-process thread
/// number, a per-process write counter and 64 random bits (hex).
pub fn temporary_name(name: &OsStr) -> std::ffi::OsString {
    let n = WRITES.fetch_add(1, Ordering::Relaxed);
    let tid = THREAD.with(|t| *t);
    let mut h = RandomState::new().build_hasher();
    h.write_u64(n);
    if let Ok(t) = SystemTime::now().duration_since(UNIX_EPOCH) {
        h.write_u128(t.as_nanos());
    }
    let mut s = std::ffi::OsString::from(".");
    s.push(name);
    s.push(format!(
        "{TEMPORARY_MARKER}{}.{tid}.{n}.{:016x}",
        std::process::id(),
        h.finish()
    ));
    s
}

/// The writer's process id if `file_name` is a temporary of a write of `name`.
fn temporary_pid(file_name: &OsStr, name: &OsStr) -> Option<u32> {
    let file_name = file_name.to_str()?;
    let rest = file_name
        .strip_prefix('.')?
        .strip_prefix(name.to_str()?)?
        .strip_prefix(TEMPORARY_MARKER)?;
    let mut parts = rest.split('.');
    let pid = parts.next()?.parse().ok()?;
    let tid = parts.next()?;
    let n = parts.next()?;
    let rand = parts.next()?;
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    (digits(tid)
        && digits(n)
        && rand.len() == 16
        && rand.bytes().all(|b| b.is_ascii_hexdigit())
        && parts.next().is_none())
    .then_some(pid)
}

/// Whether `file_name` is the temporary of some [`write_atomic`] (a reader listing a
/// folder skips these).
pub fn is_temporary(file_name: &OsStr) -> bool {
    let Some(s) = file_name.to_str() else {
        return false;
    };
    match s
        .strip_prefix('.')
        .and_then(|s| s.rfind(TEMPORARY_MARKER).map(|i| &s[..i]))
    {
        Some(name) => temporary_pid(file_name, OsStr::new(name)).is_some(),
        None => false,
    }
}

/// Refuse a target that exists and is not a regular file (a device, fifo, folder or
/// symbolic link is never replaced); the permissions of one that is.
fn check_target(path: &Path) -> io::Result<Option<fs::Permissions>> {
    match fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_file() => Ok(Some(m.permissions())),
        Ok(m) => Err(invalid(
            io::ErrorKind::InvalidInput,
            format!(
                "refusing to replace {}: only a regular file is overwritten; give the path \
                 of a new or regular file",
                type_name(m.file_type())
            ),
        )),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e),
    }
}

/// Write `bytes` to `path` atomically: either the old file or all of `bytes` is there
/// after a crash at any moment, and concurrent writers of one path each write a whole
/// file (the last rename wins).
///
/// Refuses a `path` that exists and is not a regular file. The temporary (named by
/// [`temporary_name`], in `path`'s folder) is created exclusively (`O_EXCL`), written,
/// fsynced and renamed over `path`; then the folder is fsynced. On an error before the
/// rename the temporary is removed and `path` is untouched. The new file keeps the
/// permissions of the one it replaces. An error from the folder's
/// fsync comes after the rename: the new file is in place but might not survive a power
/// loss. (The type check and the rename are two steps: something that replaces `path`
/// in between is replaced in turn.)
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_atomic_with(path, bytes, |_| Ok(()))
}

/// [`write_atomic`] with `before_rename(temporary)` run between the temporary's fsync and
/// the rename: tests inject a failure there.
pub fn write_atomic_with(
    path: &Path,
    bytes: &[u8],
    before_rename: impl FnOnce(&Path) -> io::Result<()>,
) -> io::Result<()> {
    let (name, dir) = name_and_dir(path)?;
    let permissions = check_target(path)?;
    let (tmp, mut f) = create_temporary(dir, name)?;
    let written = (|| {
        if let Some(p) = permissions {
            f.set_permissions(p)?;
        }
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        before_rename(&tmp)?;
        fs::rename(&tmp, path)
    })();
    if let Err(e) = written {
        // The write's error is the one to report; a failed removal leaves a stray
        // temporary that `clean_stale_temporaries` removes later.
        let _ = fs::remove_file(&tmp);
        return Err(e);
    }
    // Some systems do not let a folder be opened for this: then there is nothing to sync.
    match File::open(dir) {
        Ok(d) => d.sync_all(),
        Err(_) => Ok(()),
    }
}

/// Create a new temporary exclusively; a name already taken (another process with the
/// same id left it after a crash) is retried with the next name.
fn create_temporary(dir: &Path, name: &OsStr) -> io::Result<(PathBuf, File)> {
    let mut last = None;
    for _ in 0..8 {
        let tmp = dir.join(temporary_name(name));
        match OpenOptions::new().write(true).create_new(true).open(&tmp) {
            Ok(f) => return Ok((tmp, f)),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => last = Some(e),
            Err(e) => return Err(e),
        }
    }
    Err(last.unwrap_or_else(|| io::Error::other("could not create a temporary file")))
}

/// Whether process `pid` may still be running (`None`: this system cannot tell).
fn process_alive(pid: u32) -> Option<bool> {
    if cfg!(target_os = "linux") && Path::new("/proc/self").exists() {
        Some(Path::new("/proc").join(pid.to_string()).exists())
    } else {
        None
    }
}

/// Remove the temporaries that crashed writes of `path` left in its folder, and return
/// how many were removed.
///
/// Only temporaries whose writer process is gone are removed: those of this process and
/// of live processes are kept (they may be in the middle of a write). On Linux a process
/// is taken to be gone when `/proc/<pid>` is absent; elsewhere nothing is removed. Pids
/// are only meaningful within one machine and one pid namespace: do not call this on a
/// folder that writers on other machines or in other containers share.
pub fn clean_stale_temporaries(path: &Path) -> io::Result<usize> {
    let (name, dir) = name_and_dir(path)?;
    let me = std::process::id();
    let mut removed = 0;
    for entry in fs::read_dir(dir)? {
        let entry = entry?;
        let Some(pid) = temporary_pid(&entry.file_name(), name) else {
            continue;
        };
        if pid == me || process_alive(pid) != Some(false) {
            continue;
        }
        match fs::remove_file(entry.path()) {
            Ok(()) => removed += 1,
            // Another cleaner was first.
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
    }
    Ok(removed)
}

fn too_large(size: u64, max_bytes: u64) -> io::Error {
    invalid(
        io::ErrorKind::InvalidData,
        format!("file is too large: {size} bytes, at most {max_bytes} allowed"),
    )
}

fn out_of_memory(bytes: usize) -> io::Error {
    invalid(
        io::ErrorKind::OutOfMemory,
        format!("could not allocate {bytes} bytes to read the file"),
    )
}

/// Read the whole regular file at `path`, at most `max_bytes` long.
///
/// A device (`/dev/zero`), fifo, folder or other non-regular file is refused before it is
/// opened for reading (so a fifo cannot block), and again after (the open file is what
/// counts); so is a file whose size exceeds `max_bytes`. At most `max_bytes + 1` bytes are
/// read, so a file that grows meanwhile is refused too. Memory is reserved fallibly: an
/// allocation failure is an error, not an abort.
pub fn read_bounded(path: &Path, max_bytes: u64) -> io::Result<Vec<u8>> {
    let regular = |m: &fs::Metadata| {
        if m.is_file() {
            Ok(())
        } else {
            Err(invalid(
                io::ErrorKind::InvalidInput,
                format!(
                    "{} is not a regular file: give the path of a hardmount file",
                    type_name(m.file_type())
                ),
            ))
        }
    };
    regular(&fs::metadata(path)?)?;
    let f = File::open(path)?;
    let m = f.metadata()?;
    regular(&m)?;
    if m.len() > max_bytes {
        return Err(too_large(m.len(), max_bytes));
    }
    let mut buf = Vec::new();
    // `m.len() <= max_bytes`; a size that does not fit in memory fails to reserve.
    let first = usize::try_from(m.len()).map_err(|_| out_of_memory(usize::MAX))?;
    buf.try_reserve_exact(first.saturating_add(1))
        .map_err(|_| out_of_memory(first))?;
    let mut r = f.take(max_bytes.saturating_add(1));
    loop {
        if buf.len() == buf.capacity() {
            buf.try_reserve(CHUNK)
                .map_err(|_| out_of_memory(buf.len().saturating_add(CHUNK)))?;
        }
        let at = buf.len();
        // Within the reserved capacity: no allocation.
        buf.resize(buf.capacity(), 0);
        match r.read(&mut buf[at..]) {
            Ok(0) => {
                buf.truncate(at);
                break;
            }
            Ok(k) => buf.truncate(at + k),
            Err(e) if e.kind() == io::ErrorKind::Interrupted => buf.truncate(at),
            Err(e) => return Err(e),
        }
    }
    if buf.len() as u64 > max_bytes {
        return Err(invalid(
            io::ErrorKind::InvalidData,
            format!("file grew past the limit of {max_bytes} bytes while it was read"),
        ));
    }
    Ok(buf)
}

#[cfg(test)]
mod tests;
