//! The controller ABI against the core, its error paths, checkpoints, and proptests of
//! every entry point with arbitrary bytes, lengths and samples.

use std::{ffi::CString, fs};

use hardmount_core::selftuning::{
    file::{self, Checkpoint},
    guard::{FieldKind, GuardValue},
};
use hardmount_core::{ControllerSpec, Dims, FeedbackSpec, Matrices, SelfTuningConfig};
use proptest::prelude::*;

use super::*;
use crate::{hm_last_error, spec::*};

/// Stable sections `[b0, b1, b2, 1, a1, a2]`.
fn sec(p: f64) -> [f64; 6] {
    [0.5, 0.1, 0.0, 1.0, -p, 0.2]
}

/// A 2x2x2 controller with feedback, as arrays.
struct Arrays {
    h: Vec<[f64; 6]>,
    n: Vec<[f64; 6]>,
    d: Vec<[f64; 6]>,
    a: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    dd: Vec<f64>,
    fb: Vec<[f64; 6]>,
    gain: Vec<f64>,
}

fn arrays() -> Arrays {
    let nm = 3;
    let mut a = vec![0.0; nm * nm];
    a[0] = 0.5;
    a[1] = -0.3;
    a[3] = 0.3;
    a[4] = 0.5;
    a[8] = -0.4;
    let ramp = |n: usize, s: f64| (0..n).map(|i| s * ((i as f64) * 0.37).sin()).collect();
    Arrays {
        h: vec![sec(0.9); 2],
        n: vec![sec(0.5); 2],
        d: vec![sec(0.3); 2],
        a,
        b: ramp(nm * 6, 0.5),
        c: ramp(2 * nm, 0.7),
        dd: ramp(12, 0.1),
        fb: vec![[0.1, 0.1, 0.0, 1.0, -0.9, 0.0]],
        gain: vec![1.0, 0.2, -0.1, 0.8],
    }
}

impl Arrays {
    fn spec(&self) -> ControllerSpec {
        ControllerSpec::generalized_fir_felms(
            Dims {
                n_ref: 2,
                n_sens: 2,
                n_act: 2,
            },
            self.h.clone(),
            0.5,
            self.n.clone(),
            vec![self.d.clone(), self.d.clone(), self.d.clone()],
            Matrices {
                n_states: 3,
                a: self.a.clone(),
                b: self.b.clone(),
                c: self.c.clone(),
                d: self.dd.clone(),
            },
            Some(FeedbackSpec {
                fb_sos: self.fb.clone(),
                fb_gain: Some(self.gain.clone()),
            }),
            0.05,
            1e-3,
        )
    }
}

fn guard_cfg() -> GuardConfig {
    GuardConfig {
        u_max: vec![5.0, 5.0],
        ..GuardConfig::default()
    }
}

const W0: [f64; 8] = [0.1, -0.2, 0.3, 0.0, -0.1, 0.05, 0.2, -0.3];

fn file_bytes() -> Vec<u8> {
    let a = arrays();
    Controller::new(a.spec(), guard_cfg(), Some(&W0), Some(1000.0))
        .unwrap()
        .to_bytes()
}

fn from(bytes: &[u8]) -> (*mut HmController, i32) {
    let mut st = -1;
    // SAFETY: `bytes` is a live slice of its length; `st` is writable.
    let h = unsafe { hm_controller_create_from_bytes(bytes.as_ptr(), bytes.len(), &mut st) };
    (h, st)
}

fn last_error() -> String {
    let mut buf = [0 as c_char; 512];
    // SAFETY: `buf` holds 512 writable bytes.
    unsafe { hm_last_error(buf.as_mut_ptr(), buf.len()) };
    // SAFETY: hm_last_error NUL-terminates within the buffer.
    unsafe { CStr::from_ptr(buf.as_ptr()) }
        .to_string_lossy()
        .into_owned()
}

fn inputs(k: usize) -> ([f64; 2], [f64; 2]) {
    let t = k as f64;
    (
        [(0.3 * t).sin(), (0.17 * t).cos()],
        [0.5 * (0.11 * t).sin(), 0.2 * (0.23 * t).cos()],
    )
}

#[test]
fn file_controller_steps_like_the_core() {
    let bytes = file_bytes();
    let (h, st) = from(&bytes);
    assert_eq!(st, HM_OK, "{}", last_error());
    let a = arrays();
    let cfg = SelfTuningConfig::new(&a.spec())
        .unwrap()
        .with_guard(guard_cfg())
        .unwrap();
    let mut s = cfg.new_state();
    s.set_weights(&W0).unwrap();
    // SAFETY: `h` is live; every array has the controller's lengths.
    unsafe {
        assert_eq!(
            (
                hm_controller_n_ref(h),
                hm_controller_n_sens(h),
                hm_controller_n_act(h)
            ),
            (2, 2, 2)
        );
        assert_eq!(hm_controller_n_weights(h), 8);
        assert_eq!(hm_controller_fs(h), 1000.0);
        for k in 0..500 {
            let (a0, a1) = inputs(k);
            let (mut u, mut want) = ([0.0; 2], [0.0; 2]);
            assert_eq!(
                hm_controller_step(h, a0.as_ptr(), a1.as_ptr(), u.as_mut_ptr()),
                HM_OK
            );
            cfg.step(&mut s, &a0, &a1, &mut want);
            assert_eq!(u, want, "sample {k}");
        }
        let mut w = [0.0; 8];
        assert_eq!(hm_controller_get_weights(h, w.as_mut_ptr(), 8), HM_OK);
        assert_eq!(&w[..], s.weights());
        assert_ne!(w, W0, "the weights adapted");
        hm_controller_destroy(h);
    }
}

/// `a`'s spec given entry by entry to a new `hm_spec_*` handle.
///
/// # Safety
/// None beyond the ABI's: every pointer passed is a live array of the length given.
unsafe fn spec_of(a: &Arrays) -> *mut HmSpec {
    let flat = |s: &[[f64; 6]]| s.iter().flatten().copied().collect::<Vec<_>>();
    let mut s = ptr::null_mut();
    // SAFETY: as the function's; each name is a C string, each array its rows x cols.
    unsafe {
        assert_eq!(hm_spec_create(&mut s), HM_OK);
        for name in [c"n_ref", c"n_sens", c"n_act"] {
            assert_eq!(hm_spec_set_count(s, name.as_ptr(), 2), HM_OK);
        }
        for (name, v) in [(c"beta", 0.5), (c"mu_bar", 0.05), (c"eps", 1e-3)] {
            assert_eq!(hm_spec_set_scalar(s, name.as_ptr(), v), HM_OK);
        }
        let sos = [
            (c"h_sos", flat(&a.h)),
            (c"n_sos", flat(&a.n)),
            (c"fb_sos", flat(&a.fb)),
        ];
        let mats = [
            (c"mix_a", &a.a, 3),
            (c"mix_b", &a.b, 3),
            (c"mix_c", &a.c, 2),
            (c"mix_d", &a.dd, 2),
            (c"fb_gain", &a.gain, 2),
        ];
        let rows = sos.iter().map(|(n, v)| (*n, v, v.len() / 6));
        for (name, v, r) in rows.chain(mats) {
            let st = hm_spec_set_array(s, name.as_ptr(), v.as_ptr(), r, v.len() / r);
            assert_eq!(st, HM_OK, "{name:?}: {}", last_error());
        }
        let d = flat(&a.d);
        for _ in 0..3 {
            let st = hm_spec_push_array(s, c"deriv_sos".as_ptr(), d.as_ptr(), d.len() / 6, 6);
            assert_eq!(st, HM_OK);
        }
    }
    s
}

#[test]
fn a_spec_built_with_guard_parameters_steps_as_its_file() {
    let a = arrays();
    let mut g0 = HmGuardParams {
        a0_max: 0.0,
        a1_max: 0.0,
        u_max: ptr::null(),
        on_bad_data: 0,
        ramp_samples: 0,
        w_norm_max: 0.0,
        cost_ratio: 0.0,
        cost_window: 0,
        cost_min_drift: 0.0,
        cost_settle: 0,
        cost_drift: 0,
        snapshot_every: 0,
        recover_after: 0,
        stuck_after: 0,
        resume_samples: 0,
        off_ratio: 0.0,
    };
    let u_max = [5.0, 5.0];
    // SAFETY: `g0` is writable.
    assert_eq!(unsafe { hm_guard_defaults(&mut g0) }, HM_OK);
    let g = HmGuardParams {
        u_max: u_max.as_ptr(),
        ..g0
    };
    // SAFETY: every pointer holds the count given with it.
    unsafe {
        let s = spec_of(&a);
        let mut hp = ptr::null_mut();
        let st = hm_spec_build_controller(s, &g, W0.as_ptr(), W0.len(), 1000.0, &mut hp);
        assert_eq!(st, HM_OK, "{}", last_error());
        let (hf, _) = from(&file_bytes());
        for k in 0..300 {
            let (a0, a1) = inputs(k);
            let (mut u, mut v) = ([0.0; 2], [0.0; 2]);
            hm_controller_step(hp, a0.as_ptr(), a1.as_ptr(), u.as_mut_ptr());
            hm_controller_step(hf, a0.as_ptr(), a1.as_ptr(), v.as_mut_ptr());
            assert_eq!(u, v);
        }
        hm_controller_destroy(hp);
        hm_controller_destroy(hf);
        // A guard parameter out of its range, and a bad-data policy no code has.
        let mut c = ptr::null_mut();
        for (bad, what) in [
            (
                HmGuardParams {
                    cost_ratio: 0.5,
                    ..g
                },
                "cost_ratio",
            ),
            (
                HmGuardParams {
                    on_bad_data: 7,
                    ..g
                },
                "on_bad_data",
            ),
        ] {
            let st = hm_spec_build_controller(s, &bad, ptr::null(), 0, 0.0, &mut c);
            assert_eq!(st, HM_ERR_CONFIG);
            assert!(c.is_null());
            assert!(last_error().contains(what), "{}", last_error());
        }
        hm_spec_destroy(s);
    }
}

#[test]
fn refuses_corrupt_truncated_and_unknown_files() {
    let bytes = file_bytes();
    let mut flipped = bytes.clone();
    flipped[100] ^= 0x10;
    let (h, st) = from(&flipped);
    assert!(h.is_null());
    assert_eq!(st, HM_ERR_FORMAT);
    assert!(
        last_error().contains("checksum mismatch"),
        "{}",
        last_error()
    );

    let (h, st) = from(&bytes[..bytes.len() - 9]);
    assert!(h.is_null());
    assert_eq!(st, HM_ERR_FORMAT);
    assert!(last_error().contains("truncated"), "{}", last_error());

    let mut v2 = bytes.clone();
    v2[8] = 2;
    let (h, st) = from(&v2);
    assert!(h.is_null());
    assert_eq!(st, HM_ERR_VERSION);
    assert!(last_error().contains("version 2"), "{}", last_error());

    let (h, st) = from(b"not a controller file at all, just text...");
    assert!(h.is_null());
    assert_eq!(st, HM_ERR_FORMAT);
    let (h, st) = from(&[]);
    assert!(h.is_null());
    assert_eq!(st, HM_ERR_FORMAT);

    let mut st = -1;
    // SAFETY: NULL data with a nonzero length is refused before any read.
    let h = unsafe { hm_controller_create_from_bytes(ptr::null(), 10, &mut st) };
    assert!(h.is_null());
    assert_eq!(st, HM_ERR_NULL);
    let missing = CString::new("/nonexistent/dir/controller.hmc").unwrap();
    // SAFETY: a valid C string.
    let h = unsafe { hm_controller_create_from_file(missing.as_ptr(), &mut st) };
    assert!(h.is_null());
    assert_eq!(st, HM_ERR_IO);
    assert!(last_error().contains("nonexistent"));
    // SAFETY: NULL path is refused.
    assert!(unsafe { hm_controller_create_from_file(ptr::null(), ptr::null_mut()) }.is_null());
}

#[test]
fn nan_input_holds_a_finite_output_and_recovers() {
    let (h, _) = from(&file_bytes());
    // SAFETY: `h` is live; arrays have the controller's lengths.
    unsafe {
        let mut u = [0.0; 2];
        for k in 0..200 {
            let (a0, a1) = inputs(k);
            hm_controller_step(h, a0.as_ptr(), a1.as_ptr(), u.as_mut_ptr());
        }
        let good_u = u;
        let mut w_before = [0.0; 8];
        hm_controller_get_weights(h, w_before.as_mut_ptr(), 8);
        let (_, a1) = inputs(200);
        let nan = [f64::NAN, 0.0];
        assert_eq!(
            hm_controller_step(h, nan.as_ptr(), a1.as_ptr(), u.as_mut_ptr()),
            HM_OK
        );
        assert!(u.iter().all(|v| v.is_finite()));
        let f = hm_controller_faults(h);
        assert_ne!(f & HM_FAULT_NONFINITE_INPUT, 0);
        assert_ne!(f & HM_FAULT_HOLDING, 0);
        // Default policy: a ramp over 1024 samples starts from the last good output.
        for (v, g) in u.iter().zip(good_u) {
            assert!((v - g * (1.0 - 1.0 / 1024.0)).abs() < 1e-15);
        }
        let mut w = [0.0; 8];
        hm_controller_get_weights(h, w.as_mut_ptr(), 8);
        assert_eq!(w, w_before, "no update on a bad sample");
        let inf = [f64::INFINITY, 1.0];
        hm_controller_step(h, inf.as_ptr(), inf.as_ptr(), u.as_mut_ptr());
        assert!(u.iter().all(|v| v.is_finite()));
        let big = [2e6, 0.0];
        hm_controller_step(h, big.as_ptr(), a1.as_ptr(), u.as_mut_ptr());
        assert_ne!(hm_controller_faults(h) & HM_FAULT_OUT_OF_RANGE, 0);
        let mut s = HmStatus::default();
        for k in 0..100 {
            let (a0, a1) = inputs(300 + k);
            hm_controller_step(h, a0.as_ptr(), a1.as_ptr(), u.as_mut_ptr());
            hm_controller_status(h, &mut s);
            assert_eq!(s.recovering == 1, k < 63, "sample {k}");
        }
        assert_eq!(hm_controller_faults(h), 0);
        assert_eq!(s.bad_samples, 3);
        let latched = hm_controller_faults_latched(h);
        assert_ne!(latched & HM_FAULT_NONFINITE_INPUT, 0);
        assert_ne!(latched & HM_FAULT_OUT_OF_RANGE, 0);
        assert_eq!(hm_controller_clear_faults(h), HM_OK);
        assert_eq!(hm_controller_faults_latched(h), 0);
        hm_controller_destroy(h);
    }
}

#[test]
fn freeze_weights_reset_and_null_checks() {
    let (h, _) = from(&file_bytes());
    // SAFETY: `h` is live or NULL; arrays have the controller's lengths.
    unsafe {
        let mut u = [0.0; 2];
        let (a0, a1) = inputs(1);
        assert_eq!(hm_controller_freeze(h), HM_OK);
        for k in 0..50 {
            let (a0, a1) = inputs(k);
            hm_controller_step(h, a0.as_ptr(), a1.as_ptr(), u.as_mut_ptr());
        }
        let mut w = [0.0; 8];
        hm_controller_get_weights(h, w.as_mut_ptr(), 8);
        assert_eq!(w, W0);
        assert_eq!(hm_controller_resume(h), HM_OK);
        let zeros = [0.0; 8];
        assert_eq!(hm_controller_set_weights(h, zeros.as_ptr(), 8), HM_OK);
        assert_eq!(
            hm_controller_set_weights(h, zeros.as_ptr(), 7),
            HM_ERR_DIMENSION
        );
        let mut nan = zeros;
        nan[3] = f64::NAN;
        assert_eq!(
            hm_controller_set_weights(h, nan.as_ptr(), 8),
            HM_ERR_NONFINITE
        );
        assert_eq!(
            hm_controller_get_weights(h, w.as_mut_ptr(), 9),
            HM_ERR_DIMENSION
        );
        assert_eq!(
            hm_controller_get_weights(h, ptr::null_mut(), 8),
            HM_ERR_NULL
        );
        assert_eq!(hm_controller_reset(h), HM_OK);
        let mut s = HmStatus::default();
        hm_controller_status(h, &mut s);
        assert_eq!((s.samples, s.adapting), (0, 1));
        hm_controller_get_weights(h, w.as_mut_ptr(), 8);
        assert_eq!(w, W0, "reset returns to the initial weights, as in Python");

        let n = ptr::null_mut();
        assert_eq!(
            hm_controller_step(n, a0.as_ptr(), a1.as_ptr(), u.as_mut_ptr()),
            HM_ERR_NULL
        );
        assert_eq!(
            hm_controller_step(h, ptr::null(), a1.as_ptr(), u.as_mut_ptr()),
            HM_ERR_NULL
        );
        assert_eq!(
            hm_controller_step(h, a0.as_ptr(), ptr::null(), u.as_mut_ptr()),
            HM_ERR_NULL
        );
        assert_eq!(
            hm_controller_step(h, a0.as_ptr(), a1.as_ptr(), ptr::null_mut()),
            HM_ERR_NULL
        );
        for f in [
            hm_controller_freeze,
            hm_controller_resume,
            hm_controller_reset,
            hm_controller_clear_faults,
        ] {
            assert_eq!(f(n), HM_ERR_NULL);
        }
        assert_eq!(hm_controller_status(n, &mut s), HM_ERR_NULL);
        assert_eq!(hm_controller_status(h, ptr::null_mut()), HM_ERR_NULL);
        assert_eq!(hm_controller_faults(n), 0);
        assert_eq!(hm_controller_n_weights(n), 0);
        assert_eq!(hm_checkpoint_save(n, c"x".as_ptr()), HM_ERR_NULL);
        assert_eq!(hm_checkpoint_save(h, ptr::null()), HM_ERR_NULL);
        assert_eq!(hm_checkpoint_load(h, ptr::null()), HM_ERR_NULL);
        assert_eq!(hm_controller_destroy(n), HM_OK);
        assert_eq!(hm_controller_destroy(h), HM_OK);
    }
}

#[test]
fn destroyed_and_foreign_handles_are_refused() {
    let (h, _) = from(&file_bytes());
    let mut ss_status = -1;
    let (a, b, c, d) = ([0.5], [1.0], [1.0], [0.0]);
    // SAFETY: valid 1x1 matrices; `ss_status` is writable.
    let ss = unsafe {
        crate::hm_ss_create(
            1,
            1,
            1,
            a.as_ptr(),
            b.as_ptr(),
            c.as_ptr(),
            d.as_ptr(),
            &mut ss_status,
        )
    };
    assert_eq!(ss_status, HM_OK);
    let (a0, a1, mut u) = ([0.1, 0.2], [0.0, 0.1], [0.0; 2]);
    // SAFETY: `h` and `ss` are live handles of at least 8 bytes; after the destroy `h`'s box
    // is freed but its check word is cleared first and nothing reuses the memory meanwhile
    // (the single-threaded test allocates nothing between the two calls).
    unsafe {
        let foreign = ss.cast::<HmController>();
        assert_eq!(
            hm_controller_step(foreign, a0.as_ptr(), a1.as_ptr(), u.as_mut_ptr()),
            crate::HM_ERR_HANDLE
        );
        assert!(last_error().contains("controller"), "{}", last_error());
        assert_eq!(hm_controller_n_weights(foreign), 0);
        assert_eq!(hm_controller_destroy(foreign), crate::HM_ERR_HANDLE);
        assert_eq!(hm_controller_destroy(h), HM_OK);
        assert_eq!(
            hm_controller_destroy(h),
            crate::HM_ERR_HANDLE,
            "double destroy"
        );
        assert_eq!(
            hm_controller_step(h, a0.as_ptr(), a1.as_ptr(), u.as_mut_ptr()),
            crate::HM_ERR_HANDLE,
            "a destroyed handle does not step"
        );
        assert_eq!(crate::hm_ss_destroy(ss), HM_OK);
    }
}

/// The C guard parameters carry every parameter of the core's table: a distinctive value
/// in each survives the round trip through `HmGuardParams` (a field added to the core but
/// not to the C struct fails here).
#[test]
fn guard_params_carry_every_field_of_the_core() {
    for f in GuardConfig::FIELDS {
        let mut g = GuardConfig::default();
        let v = match f.kind {
            FieldKind::F64 => GuardValue::F64(12345.5),
            FieldKind::U32 => GuardValue::U32(4321),
            FieldKind::PerActuator => GuardValue::PerActuator(vec![3.0, 4.0]),
            FieldKind::Policy => GuardValue::Policy(BadDataPolicy::Hold),
        };
        g.set(f.name, v.clone()).unwrap();
        assert_ne!(g, GuardConfig::default(), "{}", f.name);
        let p = guard_params(&g);
        // SAFETY: `p` points into `g` (u_max), which lives to the end of the scope.
        let back = unsafe { guard_config(&p, 2) }.unwrap();
        assert_eq!(
            back.get(f.name),
            Some(v),
            "{} is lost in HmGuardParams",
            f.name
        );
        assert_eq!(back, g, "{}", f.name);
    }
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hardmount-ffi-{name}-{}", std::process::id()));
    let _ = fs::remove_dir_all(&d);
    fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn checkpoints_round_trip_and_survive_a_crash() {
    let dir = temp_dir("ckpt");
    let path = dir.join("w.hmw");
    let cpath = CString::new(path.to_str().unwrap()).unwrap();
    let (h, _) = from(&file_bytes());
    // SAFETY: `h` is live; arrays have the controller's lengths.
    unsafe {
        let mut u = [0.0; 2];
        for k in 0..300 {
            let (a0, a1) = inputs(k);
            hm_controller_step(h, a0.as_ptr(), a1.as_ptr(), u.as_mut_ptr());
        }
        let mut w = [0.0; 8];
        hm_controller_get_weights(h, w.as_mut_ptr(), 8);
        assert_eq!(
            hm_checkpoint_save(h, cpath.as_ptr()),
            HM_OK,
            "{}",
            last_error()
        );
        let saved = fs::read(&path).unwrap();

        // A crash between fsync and rename: the old checkpoint stays, no temporary file.
        let other = file::checkpoint_bytes(&Checkpoint {
            weights: vec![9.0; 8],
            n_regressor: 4,
            n_act: 2,
            samples: 0,
            faults_latched: 0,
            controller_crc: 0,
        });
        let crash = fsio::write_atomic_with(&path, &other, |_| Err(io::Error::other("crash")));
        assert!(crash.is_err());
        assert_eq!(fs::read(&path).unwrap(), saved);
        assert_eq!(
            fs::read_dir(&dir).unwrap().count(),
            1,
            "temporary file removed"
        );
        // A half-written temporary file left by a killed process does not matter either.
        fs::write(
            dir.join(".w.hmw.hm-tmp.4194305.1.0.0000000000000000"),
            &other[..other.len() / 2],
        )
        .unwrap();

        let zeros = [0.0; 8];
        hm_controller_set_weights(h, zeros.as_ptr(), 8);
        assert_eq!(
            hm_checkpoint_load(h, cpath.as_ptr()),
            HM_OK,
            "{}",
            last_error()
        );
        let mut back = [0.0; 8];
        hm_controller_get_weights(h, back.as_mut_ptr(), 8);
        assert_eq!(back, w);

        // Corrupt and foreign checkpoints are refused and change nothing.
        let mut bad = saved.clone();
        bad[40] ^= 1;
        fs::write(&path, &bad).unwrap();
        assert_eq!(hm_checkpoint_load(h, cpath.as_ptr()), HM_ERR_FORMAT);
        let wrong_size = file::checkpoint_bytes(&Checkpoint {
            weights: vec![0.0; 12],
            n_regressor: 6,
            n_act: 2,
            samples: 0,
            faults_latched: 0,
            controller_crc: 0,
        });
        fs::write(&path, &wrong_size).unwrap();
        assert_eq!(hm_checkpoint_load(h, cpath.as_ptr()), HM_ERR_MISMATCH);
        let wrong_crc = file::checkpoint_bytes(&Checkpoint {
            weights: vec![0.0; 8],
            n_regressor: 4,
            n_act: 2,
            samples: 0,
            faults_latched: 0,
            controller_crc: 1234,
        });
        fs::write(&path, &wrong_crc).unwrap();
        assert_eq!(hm_checkpoint_load(h, cpath.as_ptr()), HM_ERR_MISMATCH);
        fs::write(&path, file_bytes()).unwrap();
        assert_eq!(hm_checkpoint_load(h, cpath.as_ptr()), HM_ERR_FORMAT);
        assert!(last_error().contains("wrong kind"), "{}", last_error());
        hm_controller_get_weights(h, back.as_mut_ptr(), 8);
        assert_eq!(back, w);
        let nowhere = CString::new(dir.join("no/such/dir/w.hmw").to_str().unwrap()).unwrap();
        assert_eq!(hm_checkpoint_save(h, nowhere.as_ptr()), HM_ERR_IO);
        hm_controller_destroy(h);
    }
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn fault_constants_match_the_core() {
    let pairs = [
        (HM_FAULT_NONFINITE_INPUT, flags::NONFINITE_INPUT),
        (HM_FAULT_OUT_OF_RANGE, flags::OUT_OF_RANGE),
        (HM_FAULT_STUCK_INPUT, flags::STUCK_INPUT),
        (HM_FAULT_SATURATED, flags::SATURATED),
        (HM_FAULT_DIVERGED, flags::DIVERGED),
        (HM_FAULT_ROLLED_BACK, flags::ROLLED_BACK),
        (HM_FAULT_NONFINITE_OUTPUT, flags::NONFINITE_OUTPUT),
        (HM_FAULT_HOLDING, flags::HOLDING),
        (HM_FAULT_RECOVERING, flags::RECOVERING),
    ];
    for (c, r) in pairs {
        assert_eq!(c, r);
    }
}

/// One arbitrary sample value: ordinary, huge, or non-finite.
fn sample() -> impl Strategy<Value = f64> {
    prop_oneof![
        8 => -10.0..10.0f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => -1e300..1e300f64,
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// Arbitrary bytes never load and never panic.
    #[test]
    fn arbitrary_bytes_are_refused(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        let (h, st) = from(&bytes);
        prop_assert!(h.is_null());
        prop_assert!(st == HM_ERR_FORMAT || st == HM_ERR_VERSION, "status {}", st);
    }

    /// Any truncation or bit flip of a valid file is refused.
    #[test]
    fn damaged_files_are_refused(cut in 0usize..2000, flip in 0usize..16000, truncate: bool) {
        let bytes = file_bytes();
        let damaged = if truncate {
            bytes[..cut % bytes.len()].to_vec()
        } else {
            let mut b = bytes.clone();
            let i = flip % (8 * b.len());
            b[i / 8] ^= 1 << (i % 8);
            b
        };
        let (h, st) = from(&damaged);
        prop_assert!(h.is_null());
        prop_assert!(st == HM_ERR_FORMAT || st == HM_ERR_VERSION, "status {}", st);
    }

    /// Whatever the samples, every step returns HM_OK with a finite output within the
    /// actuator limits, and the weights stay finite.
    #[test]
    fn steps_are_always_finite_and_limited(
        frames in proptest::collection::vec(proptest::array::uniform4(sample()), 1..200)
    ) {
        let (h, _) = from(&file_bytes());
        let mut u = [0.0; 2];
        for f in &frames {
            // SAFETY: `h` is live; arrays of the controller's lengths.
            let st = unsafe { hm_controller_step(h, f[..2].as_ptr(), f[2..].as_ptr(), u.as_mut_ptr()) };
            prop_assert_eq!(st, HM_OK);
            prop_assert!(u.iter().all(|v| v.is_finite() && v.abs() <= 5.0), "{:?}", u);
        }
        let mut w = [0.0; 8];
        // SAFETY: as above.
        unsafe { hm_controller_get_weights(h, w.as_mut_ptr(), 8) };
        prop_assert!(w.iter().all(|v| v.is_finite()));
        // SAFETY: `h` is live and freed once.
        unsafe { hm_controller_destroy(h) };
    }

    /// Weight access checks the length and the values.
    #[test]
    fn weight_access_checks_lengths(len in 0usize..20, v in sample()) {
        let (h, _) = from(&file_bytes());
        let w = vec![v; len];
        let mut out = vec![0.0; len];
        // SAFETY: `h` is live; `w`, `out` hold `len` doubles.
        let (set, get) = unsafe {
            (hm_controller_set_weights(h, w.as_ptr(), len), hm_controller_get_weights(h, out.as_mut_ptr(), len))
        };
        if len != 8 {
            prop_assert_eq!(set, HM_ERR_DIMENSION);
            prop_assert_eq!(get, HM_ERR_DIMENSION);
        } else if v.is_finite() && v.abs() * 8f64.sqrt() <= Limits::DEFAULT.max_w_norm {
            prop_assert_eq!(set, HM_OK);
            prop_assert_eq!(out, w);
        } else if v.is_finite() {
            // beyond the bound loaded weights pass: refused, nothing changed
            prop_assert_eq!(set, HM_ERR_CONFIG);
            prop_assert_eq!(&out[..], &W0[..]);
        } else {
            prop_assert_eq!(set, HM_ERR_NONFINITE);
            prop_assert_eq!(&out[..], &W0[..]);
        }
        // SAFETY: `h` is live and freed once.
        unsafe { hm_controller_destroy(h) };
    }
}
