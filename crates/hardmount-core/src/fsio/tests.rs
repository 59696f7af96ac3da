//! The atomic writer and the bounded reader: refusals, failure clean-up, stale temporaries,
//! writers and readers racing on one path, and SIGKILL in the middle of writes.

use std::{
    io::{BufRead, BufReader},
    process::{Command, Stdio},
    sync::{
        atomic::{AtomicBool, AtomicUsize},
        Arc,
    },
    thread,
    time::{Duration, Instant},
};

use super::*;
use crate::container::{Container, Writer, KIND_WEIGHTS};
#[cfg(unix)]
use std::os::unix::fs::FileTypeExt;

/// A fresh, empty folder for one test.
fn scratch(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hm-fsio-{}-{test}", std::process::id()));
    let _ = fs::remove_dir_all(&d);
    fs::create_dir_all(&d).unwrap();
    d
}

/// The values of payload `seq` of `writer`: deterministic, so a reader can rebuild them.
fn values(writer: i64, seq: i64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| (writer * 1_000_003 + seq * 7919 + i as i64) as f64 * 0.5)
        .collect()
}

/// A self-checking payload (container CRC): `writer`, `seq` and a run of values whose
/// length depends on `seq`, between `base` and `3 base` values.
fn payload(writer: i64, seq: i64, base: usize) -> Vec<u8> {
    let n = base + (seq as usize * 7919) % (2 * base);
    let mut w = Writer::new(KIND_WEIGHTS);
    w.i64("writer", writer)
        .i64("seq", seq)
        .f64("data", &[n as u64], &values(writer, seq, n));
    w.finish()
}

/// `(writer, seq)` if `bytes` is exactly one of the payloads [`payload`] writes.
fn check_payload(bytes: &[u8]) -> Result<(i64, i64), String> {
    let c = Container::parse(bytes).map_err(|e| format!("{} bytes: {e}", bytes.len()))?;
    let get = |name| {
        c.get(name)
            .and_then(|e| e.i64_values())
            .and_then(|v| v.first().copied())
            .ok_or(format!("no {name}"))
    };
    let (writer, seq) = (get("writer")?, get("seq")?);
    let data = c
        .get("data")
        .and_then(|e| e.f64_values())
        .ok_or("no data")?;
    if data != values(writer, seq, data.len()) {
        return Err(format!("data of writer {writer}, seq {seq} differ"));
    }
    Ok((writer, seq))
}

fn temporaries(dir: &Path) -> usize {
    fs::read_dir(dir)
        .unwrap()
        .filter(|e| is_temporary(&e.as_ref().unwrap().file_name()))
        .count()
}

#[test]
fn round_trip_and_temporary_names() {
    let d = scratch("round-trip");
    let p = d.join("w.hmw");
    write_atomic(&p, b"first").unwrap();
    write_atomic(&p, b"second, longer").unwrap();
    assert_eq!(read_bounded(&p, 100).unwrap(), b"second, longer");
    assert_eq!(read_bounded(&p, 14).unwrap(), b"second, longer");
    let err = read_bounded(&p, 13).unwrap_err();
    assert_eq!(err.kind(), io::ErrorKind::InvalidData);
    assert_eq!(
        err.to_string(),
        "file is too large: 14 bytes, at most 13 allowed"
    );
    assert_eq!(temporaries(&d), 0);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        fs::set_permissions(&p, fs::Permissions::from_mode(0o640)).unwrap();
        write_atomic(&p, b"third").unwrap();
        let mode = fs::metadata(&p).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o640, "{mode:o}");
    }

    let (a, b) = (
        temporary_name(OsStr::new("w.hmw")),
        temporary_name(OsStr::new("w.hmw")),
    );
    assert_ne!(a, b);
    let prefix = format!(".w.hmw.hm-tmp.{}.", std::process::id());
    assert!(a.to_str().unwrap().starts_with(&prefix), "{a:?}");
    assert!(is_temporary(&a) && is_temporary(&b));
    assert_eq!(
        temporary_pid(&a, OsStr::new("w.hmw")),
        Some(std::process::id())
    );
    assert_eq!(temporary_pid(&a, OsStr::new("w")), None);
    for not in [
        "w.hmw",
        ".w.hmw.tmp123",
        ".w.hmw.hm-tmp.1.2.3",
        ".w.hmw.hm-tmp.1.2.3.xyz",
    ] {
        assert!(!is_temporary(OsStr::new(not)), "{not}");
    }
    // A name with the marker in it is still parsed from the right.
    let odd = temporary_name(OsStr::new("a.hm-tmp.b"));
    assert!(is_temporary(&odd));
    assert_eq!(
        temporary_pid(&odd, OsStr::new("a.hm-tmp.b")),
        Some(std::process::id())
    );
    fs::remove_dir_all(&d).unwrap();
}

#[test]
fn non_regular_files_are_refused() {
    let d = scratch("non-regular");
    let err = read_bounded(Path::new("/dev/zero"), 1 << 20).unwrap_err();
    assert_eq!(err.kind(), io::ErrorKind::InvalidInput);
    assert!(
        err.to_string().contains("a device is not a regular file"),
        "{err}"
    );
    let err = read_bounded(&d, 1 << 20).unwrap_err();
    assert!(
        err.to_string()
            .contains("a directory is not a regular file"),
        "{err}"
    );

    // A folder in the target's place is neither replaced nor entered.
    let sub = d.join("sub");
    fs::create_dir(&sub).unwrap();
    let err = write_atomic(&sub, b"x").unwrap_err();
    assert!(
        err.to_string()
            .starts_with("refusing to replace a directory"),
        "{err}"
    );
    assert!(sub.is_dir());
    assert!(write_atomic(&d.join(""), b"x").is_err());

    let fifo = d.join("fifo");
    if Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .is_ok_and(|s| s.success())
    {
        // Would block forever if the reader opened it.
        let err = read_bounded(&fifo, 10).unwrap_err();
        assert!(
            err.to_string().contains("a fifo is not a regular file"),
            "{err}"
        );
        let err = write_atomic(&fifo, b"x").unwrap_err();
        assert!(
            err.to_string().contains("refusing to replace a fifo"),
            "{err}"
        );
        assert!(fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo());
    }
    #[cfg(unix)]
    {
        let link = d.join("link");
        std::os::unix::fs::symlink("/dev/null", &link).unwrap();
        let err = write_atomic(&link, b"x").unwrap_err();
        assert!(err.to_string().contains("a symbolic link"), "{err}");
        assert!(read_bounded(&link, 10).is_err());
    }
    assert_eq!(temporaries(&d), 0);
    fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_failed_write_leaves_the_old_file_and_no_temporary() {
    let d = scratch("failed");
    let p = d.join("w.hmw");
    write_atomic(&p, b"old").unwrap();
    let mut seen = None;
    let err = write_atomic_with(&p, b"new", |tmp| {
        assert_eq!(fs::read(tmp).unwrap(), b"new");
        seen = Some(tmp.to_path_buf());
        Err(io::Error::other("disk on fire"))
    })
    .unwrap_err();
    assert_eq!(err.to_string(), "disk on fire");
    assert!(!seen.unwrap().exists());
    assert_eq!(fs::read(&p).unwrap(), b"old");
    assert_eq!(temporaries(&d), 0);
    // A missing folder is the open's error.
    assert_eq!(
        write_atomic(&d.join("no/such/w.hmw"), b"x")
            .unwrap_err()
            .kind(),
        io::ErrorKind::NotFound
    );
    fs::remove_dir_all(&d).unwrap();
}

#[test]
fn stale_temporaries_of_dead_writers_are_removed_live_ones_kept() {
    let d = scratch("stale");
    let p = d.join("w.hmw");
    write_atomic(&p, b"whole").unwrap();
    let mut child = Command::new("true").spawn().unwrap();
    let dead = child.id();
    child.wait().unwrap();
    let name = |pid: u32| format!(".w.hmw{TEMPORARY_MARKER}{pid}.0.7.0123456789abcdef");
    for f in [
        name(dead),
        name(std::process::id()), // this process: maybe mid-write
        name(1),                  // init: alive
        format!(".other{TEMPORARY_MARKER}{dead}.0.7.0123456789abcdef"),
    ] {
        fs::write(d.join(f), b"half").unwrap();
    }
    assert_eq!(clean_stale_temporaries(&p).unwrap(), 1);
    assert!(!d.join(name(dead)).exists());
    assert!(d.join(name(std::process::id())).exists());
    assert!(d.join(name(1)).exists());
    assert_eq!(fs::read(&p).unwrap(), b"whole");
    assert_eq!(clean_stale_temporaries(&p).unwrap(), 0);
    fs::remove_dir_all(&d).unwrap();
}

/// 4 writers and 2 readers on one path for 2 s: every write succeeds, every read is one
/// whole payload, and no temporary is left.
#[test]
fn writers_and_readers_race_on_one_path() {
    let d = scratch("race");
    let p = Arc::new(d.join("w.hmw"));
    write_atomic(&p, &payload(99, 0, 64)).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let (reads, failures) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
    let writers: Vec<_> = (0..4)
        .map(|w| {
            let (p, stop) = (p.clone(), stop.clone());
            thread::spawn(move || {
                let mut seq = 0;
                while !stop.load(Ordering::Relaxed) {
                    seq += 1;
                    write_atomic(&p, &payload(w, seq, 256))
                        .unwrap_or_else(|e| panic!("writer {w}, write {seq}: {e}"));
                }
                seq
            })
        })
        .collect();
    let readers: Vec<_> = (0..2)
        .map(|_| {
            let (p, stop, reads, failures) =
                (p.clone(), stop.clone(), reads.clone(), failures.clone());
            thread::spawn(move || {
                let mut first = None;
                while !stop.load(Ordering::Relaxed) {
                    let got = read_bounded(&p, 1 << 20)
                        .map_err(|e| e.to_string())
                        .and_then(|b| check_payload(&b));
                    reads.fetch_add(1, Ordering::Relaxed);
                    if let Err(e) = got {
                        failures.fetch_add(1, Ordering::Relaxed);
                        first.get_or_insert(e);
                    }
                }
                first
            })
        })
        .collect();
    thread::sleep(Duration::from_secs(2));
    stop.store(true, Ordering::Relaxed);
    let writes: i64 = writers.into_iter().map(|t| t.join().unwrap()).sum();
    let first_failure = readers.into_iter().find_map(|t| t.join().unwrap());
    let (reads, failures) = (
        reads.load(Ordering::Relaxed),
        failures.load(Ordering::Relaxed),
    );
    eprintln!("{writes} writes, {reads} reads, {failures} failures");
    assert_eq!(
        failures, 0,
        "{failures} of {reads} reads failed: {first_failure:?}"
    );
    assert!(
        writes >= 40 && reads >= 40,
        "{writes} writes, {reads} reads"
    );
    check_payload(&read_bounded(&p, 1 << 20).unwrap()).unwrap();
    assert_eq!(temporaries(&d), 0);
    fs::remove_dir_all(&d).unwrap();
}

/// Set in the environment of the child of [`killed_writers_leave_a_whole_file`]: the path
/// it writes.
const CHILD_ENV: &str = "HARDMOUNT_FSIO_KILL_CHILD";

/// The child of [`killed_writers_leave_a_whole_file`]: writes one path in a loop until it
/// is killed, saying "ready" on stdout after its first write.
#[test]
#[ignore = "run by killed_writers_leave_a_whole_file as its child process"]
fn kill_child() {
    let Some(path) = std::env::var_os(CHILD_ENV) else {
        return;
    };
    let path = PathBuf::from(path);
    let me = i64::from(std::process::id());
    // Built before the loop, so that the child spends its time in `write_atomic`.
    let payloads: Vec<_> = (1..=4).map(|seq| payload(me, seq, 8192)).collect();
    for (k, bytes) in payloads.iter().cycle().enumerate() {
        write_atomic(&path, bytes).unwrap();
        if k == 0 {
            let mut out = io::stdout();
            out.write_all(b"hm-fsio-child-ready\n").unwrap();
            out.flush().unwrap();
        }
    }
}

/// 200 child processes write one path in a loop and are killed with SIGKILL at a random
/// moment: after every kill the path holds one whole payload, and the temporaries the
/// kills left are removed by `clean_stale_temporaries`.
#[test]
fn killed_writers_leave_a_whole_file() {
    const KILLS: usize = 200;
    let d = scratch("kill");
    let p = d.join("w.hmw");
    write_atomic(&p, &payload(0, 0, 64)).unwrap();
    let exe = std::env::current_exe().unwrap();
    let start = Instant::now();
    let mut rng = 0x9e37_79b9_7f4a_7c15_u64;
    let (mut changed, mut last, mut stray) = (0, (0, 0), 0);
    for k in 0..KILLS {
        let mut child = Command::new(&exe)
            .args([
                "--exact",
                "fsio::tests::kill_child",
                "--ignored",
                "--nocapture",
            ])
            .env(CHILD_ENV, &p)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let mut ready = false;
        for line in BufReader::new(child.stdout.take().unwrap()).lines() {
            if line.unwrap() == "hm-fsio-child-ready" {
                ready = true;
                break;
            }
        }
        assert!(ready, "kill {k}: the child never wrote");
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        thread::sleep(Duration::from_micros(rng % 3000));
        child.kill().unwrap();
        child.wait().unwrap();
        let got = read_bounded(&p, 1 << 22)
            .map_err(|e| e.to_string())
            .and_then(|b| check_payload(&b))
            .unwrap_or_else(|e| panic!("after kill {k}: {e}"));
        changed += usize::from(got != last);
        last = got;
        stray += clean_stale_temporaries(&p).unwrap();
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "only {k} kills in 60 s"
        );
    }
    eprintln!(
        "{KILLS} kills in {:.1} s, {changed} changes, {stray} stray temporaries removed",
        start.elapsed().as_secs_f64()
    );
    assert_eq!(temporaries(&d), 0);
    // The children were killed while writing: the file kept changing and some kills left
    // a temporary behind.
    assert!(changed >= KILLS / 2, "the file changed {changed} times");
    assert!(stray > 0, "no kill landed in the middle of a write");
    fs::remove_dir_all(&d).unwrap();
}
