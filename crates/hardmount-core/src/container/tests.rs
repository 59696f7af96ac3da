//! The container and the controller file: round trips, every refusal, and proptests that
//! arbitrary, truncated, bit-flipped and re-sealed files give `Err`, never a panic.

use alloc::{vec, vec::Vec};

use proptest::prelude::*;

use super::*;
use crate::selftuning::file::{self, Checkpoint};
use crate::{
    test_noise, Controller, ControllerSpec, Dims, FeedbackSpec, GuardConfig, Matrices,
    SelfTuningConfig,
};

#[test]
fn crc32_is_zlibs() {
    assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    assert_eq!(crc32(b""), 0);
    // zlib.crc32(b"The quick brown fox jumps over the lazy dog")
    assert_eq!(
        crc32(b"The quick brown fox jumps over the lazy dog"),
        0x414F_A339
    );
}

fn sample_file() -> Vec<u8> {
    let mut w = Writer::new(KIND_CONTROLLER);
    w.i64("n", 5)
        .f64("x", &[2, 3], &[1.0, 2.0, 3.0, 4.0, 5.0, f64::INFINITY])
        .f64("s", &[], &[0.5])
        .text("meta.model", "Stewart platform");
    w.finish()
}

#[test]
fn round_trip() {
    let b = sample_file();
    let c = Container::parse(&b).unwrap();
    assert_eq!(c.kind(), KIND_CONTROLLER);
    assert_eq!(c.entries().len(), 4);
    assert_eq!(c.count("n", 10).unwrap(), 5);
    let (x, shape) = c.f64_array("x", &[Shape::ANY, 3]).unwrap();
    assert_eq!(shape.dims(), &[2, 3]);
    assert_eq!(x[5], f64::INFINITY);
    assert_eq!(c.f64_scalar("s").unwrap(), 0.5);
    assert_eq!(
        c.get("meta.model").unwrap().text(),
        Some("Stewart platform")
    );
    assert_eq!(
        c.f64_array("x", &[3, 2]).unwrap_err().to_string(),
        "entry \"x\" must have shape (3, 2), got (2, 3)"
    );
    assert!(matches!(c.count("n", 4), Err(FormatError::Value { .. })));
    assert!(matches!(
        c.f64_scalar("n"),
        Err(FormatError::WrongType { .. })
    ));
    assert_eq!(
        c.f64_scalar("nope"),
        Err(FormatError::Missing { name: "nope" })
    );
    assert!(matches!(
        Container::parse_kind(&b, KIND_WEIGHTS),
        Err(FormatError::WrongKind { .. })
    ));
}

#[test]
fn refusals_say_what_is_wrong() {
    let b = sample_file();
    let msg = |bytes: &[u8]| Container::parse(bytes).unwrap_err().to_string();
    assert!(msg(&b[..10]).contains("not a hardmount file"));
    let mut m = b.clone();
    m[0] = b'X';
    assert!(msg(&m).contains("does not start with"));
    let mut v = b.clone();
    v[8] = 9;
    assert_eq!(
        msg(&v),
        "unsupported file format version 9: this build reads version 1"
    );
    assert!(msg(&b[..b.len() - 1]).contains("truncated"));
    let mut long = b.clone();
    long.push(0);
    assert!(msg(&long).contains("trailing bytes"));
    let mut flip = b.clone();
    flip[40] ^= 4;
    assert!(msg(&flip).starts_with("checksum mismatch"));
}

/// The message of a [`FormatError::TooLarge`] naming `field`, or a panic.
fn too_large(r: Result<impl core::fmt::Debug, FormatError>, field: &str) -> alloc::string::String {
    match r {
        Err(e @ FormatError::TooLarge { limit, .. }) if limit.field() == field => e.to_string(),
        other => panic!("expected a {field} refusal, got {other:?}"),
    }
}

#[test]
fn declared_sizes_beyond_the_limits_are_refused_before_reading() {
    let b = sample_file();
    let small = Limits {
        max_file_bytes: b.len() as u64 - 1,
        ..Limits::DEFAULT
    };
    let msg = too_large(Container::parse_with(&b, &small), "max_file_bytes");
    assert_eq!(
        msg,
        format!(
            "the file is {} bytes, more than the limit of {} bytes (Limits::max_file_bytes); \
             a larger file needs a larger limit",
            b.len(),
            b.len() - 1
        )
    );
    // A file over the default 16 MiB is refused before its checksum is computed.
    let mut huge = vec![0u8; (16 << 20) + 1];
    huge[..HEADER_LEN].copy_from_slice(&b[..HEADER_LEN]);
    let n = huge.len() as u64;
    huge[16..24].copy_from_slice(&n.to_le_bytes());
    too_large(Container::parse(&huge), "max_file_bytes");
    // ... and so is a short file whose header claims more, before the length check.
    let mut claims = b.clone();
    claims[16..24].copy_from_slice(&(1u64 << 40).to_le_bytes());
    too_large(Container::parse(&claims), "max_file_bytes");

    let mut many = b[..b.len() - TRAILER_LEN].to_vec();
    many[24..28].copy_from_slice(&5000u32.to_le_bytes());
    too_large(Container::parse(&seal(many)), "max_entries");

    let short_names = Limits {
        max_name_len: 4,
        ..Limits::DEFAULT
    };
    too_large(Container::parse_with(&b, &short_names), "max_name_len");
    assert!(Container::parse_with(
        &b,
        &Limits {
            max_name_len: 10,
            ..Limits::DEFAULT
        }
    )
    .is_ok());

    // 10^6 sections declared in a 100-byte file: refused by the element bound, not by
    // running past the end.
    let mut w = Writer::new(KIND_CONTROLLER);
    w.head("h_sos", Dtype::F64, &[1_000_000, 6]);
    let msg = too_large(Container::parse(&w.finish()), "max_elements");
    assert!(
        msg.starts_with("the arrays together is 6000000 elements"),
        "{msg}"
    );
    let few = Limits {
        max_elements: 23,
        ..Limits::DEFAULT
    };
    too_large(Container::parse_with(&b, &few), "max_elements");
    assert!(Container::parse_with(
        &b,
        &Limits {
            max_elements: 24,
            ..Limits::DEFAULT
        }
    )
    .is_ok());
}

/// A well-formed file of 4096 reference channels and 3200 sections (about 547 kB): the
/// container reads it, and the channel and section accessors refuse it by name.
#[test]
fn controller_sized_beyond_the_limits_is_refused_by_name() {
    let mut w = Writer::new(KIND_CONTROLLER);
    w.i64("n_ref", 4096).i64("n_sens", 6).i64("n_act", 6);
    let rows: Vec<f64> = (0..19_200).map(f64::from).collect();
    w.f64("h_sos", &[3200, 6], &rows);
    w.f64("w", &[6, 8192], &vec![0.0; 6 * 8192]);
    let b = w.finish();
    assert!((540_000..560_000).contains(&b.len()), "{} bytes", b.len());
    let c = Container::parse(&b).unwrap();
    assert_eq!(
        c.channels("n_ref").unwrap_err().to_string(),
        "n_ref is 4096 channels, more than the limit of 64 channels (Limits::max_channels); \
         a larger file needs a larger limit"
    );
    assert_eq!(c.channels("n_sens").unwrap(), 6);
    too_large(c.sos("h_sos"), "max_sections");
    let wide = Limits {
        max_channels: 4096,
        max_sections: 3200,
        ..Limits::DEFAULT
    };
    let c = Container::parse_with(&b, &wide).unwrap();
    assert_eq!(c.limits(), &wide);
    assert_eq!(c.channels("n_ref").unwrap(), 4096);
    let sos = c.sos("h_sos").unwrap();
    assert_eq!(sos.len(), 3200);
    assert_eq!(sos[1], [6.0, 7.0, 8.0, 9.0, 10.0, 11.0]);
    assert_eq!(sos[3199][5], 19_199.0);
    assert!(matches!(c.sos("w"), Err(FormatError::WrongShape { .. })));

    let l = Limits::DEFAULT;
    assert_eq!(l.product("state", &[64, 128, 512]).unwrap(), 64 * 128 * 512);
    too_large(
        l.product("state", &[4096, 8192, 1_000_000]),
        "max_state_values",
    );
    too_large(l.product("state", &[u64::MAX, 3]), "max_state_values");
}

#[test]
fn allocation_failure_is_an_error() {
    assert_eq!(
        try_vec::<f64>(usize::MAX / 4, "the test").unwrap_err(),
        FormatError::OutOfMemory {
            what: "the test",
            bytes: u64::MAX
        }
    );
    assert!(try_vec::<f64>(16, "the test").unwrap().capacity() >= 16);
}

/// Re-seal `body` (header + entries) with a correct length and CRC, so that the parser
/// gets past the checksum and its entry table is exercised.
fn seal(mut body: Vec<u8>) -> Vec<u8> {
    if body.len() < HEADER_LEN {
        body.resize(HEADER_LEN, 0);
    }
    body[..8].copy_from_slice(&MAGIC);
    body[8..12].copy_from_slice(&VERSION.to_le_bytes());
    let len = (body.len() + TRAILER_LEN) as u64;
    body[16..24].copy_from_slice(&len.to_le_bytes());
    let crc = crc32(&body);
    body.extend_from_slice(&crc.to_le_bytes());
    body
}

fn spec_bytes() -> Vec<u8> {
    let sec = |p: f64| [0.5, 0.1, 0.0, 1.0, -p, 0.2];
    let (h, n, d) = (vec![sec(0.9); 2], vec![sec(0.5)], vec![sec(0.3); 2]);
    let mut a = vec![0.0; 9];
    a[0] = 0.5;
    a[4] = -0.3;
    a[8] = 0.2;
    let (b, c, dd) = (test_noise(1, 18), test_noise(2, 6), test_noise(3, 12));
    let gain = [1.0, 0.0, 0.0, 1.0];
    let fb = [[0.1, 0.1, 0.0, 1.0, -0.9, 0.0]];
    let spec = ControllerSpec::generalized_fir_felms(
        Dims {
            n_ref: 2,
            n_sens: 2,
            n_act: 2,
        },
        h,
        0.5,
        n,
        vec![d.clone(), d.clone(), d],
        Matrices {
            n_states: 3,
            a,
            b,
            c,
            d: dd,
        },
        Some(FeedbackSpec {
            fb_sos: fb.to_vec(),
            fb_gain: Some(gain.to_vec()),
        }),
        0.01,
        1e-3,
    );
    let w = test_noise(4, 8);
    let built =
        Controller::new(spec.clone(), GuardConfig::default(), Some(&w), Some(6400.0)).unwrap();
    let bytes = built.to_bytes();
    let mut f = Controller::from_bytes(&bytes).unwrap();
    assert_eq!(
        f, built,
        "a controller file reads back as the controller that wrote it"
    );
    assert_eq!(f.identity(), crc32(&bytes[..bytes.len() - 4]));
    let direct = SelfTuningConfig::new(&spec).unwrap();
    assert_eq!(f.initial_weights(), &w[..]);
    assert_eq!(f.fs(), Some(6400.0));
    let mut s2 = direct.new_state();
    s2.set_weights(&w).unwrap();
    let (mut u1, mut u2) = ([0.0; 2], [0.0; 2]);
    for k in 0..200 {
        let x = [(k as f64 * 0.3).sin(), (k as f64 * 0.2).cos()];
        f.step(&x, &[x[1], -x[0]], &mut u1);
        direct.step(&mut s2, &x, &[x[1], -x[0]], &mut u2);
        assert_eq!(u1, u2);
    }
    bytes
}

#[test]
fn controller_file_round_trip_and_missing_entries() {
    let bytes = spec_bytes();
    let c = Container::parse(&bytes).unwrap();
    // Drop one required entry at a time: each is named in the error.
    for skip in 0..c.entries().len() {
        let name = c.entries()[skip].name();
        let mut w = Writer::new(KIND_CONTROLLER);
        for (i, e) in c.entries().iter().enumerate() {
            if i == skip {
                continue;
            }
            let shape = e.shape();
            let dims = shape.dims();
            match e.dtype() {
                Dtype::F64 => w.f64(e.name(), dims, &e.f64_values().unwrap()),
                Dtype::I64 => w.i64(e.name(), e.i64_values().unwrap()[0]),
                Dtype::Text => w.text(e.name(), e.text().unwrap()),
            };
        }
        let r = Controller::from_bytes(&w.finish());
        match name {
            // Optional: a pure-gain or a pure-cascade feedback; the ramp length is only
            // read for the ramp policy (the default).
            "fb_sos" | "fb_gain" | "fs" | "guard.resume_samples" | "guard.off_ratio" => {
                assert!(r.is_ok(), "{name}")
            }
            // Without its last bank the error filter has two: the mixing system's inputs
            // no longer fit, and that is what the error names.
            "deriv_sos.2" => {
                let err = r.unwrap_err().to_string();
                assert!(err.contains("mix_b"), "{name}: {err}");
            }
            _ => {
                let err = r.unwrap_err();
                assert!(err.to_string().contains(name), "{name}: {err}");
            }
        }
    }
}

#[test]
fn checkpoint_round_trip() {
    let cp = Checkpoint {
        weights: test_noise(5, 12),
        n_regressor: 6,
        n_act: 2,
        samples: 1234,
        faults_latched: 5,
        controller_crc: 0xdead_beef,
    };
    let b = file::checkpoint_bytes(&cp);
    assert_eq!(file::load_checkpoint(&b).unwrap(), cp);
    assert!(matches!(
        Controller::from_bytes(&b),
        Err(FormatError::WrongKind {
            expected: 1,
            got: 2
        })
    ));
    let mut nan = cp.clone();
    nan.weights[2] = f64::NAN;
    assert!(file::load_checkpoint(&file::checkpoint_bytes(&nan)).is_err());
}

/// Weights a controller is loaded with pass the bounds of adapted ones: the guard's
/// `w_norm_max` and `Limits::max_w_norm` (finite weights of 1e300 drove u to 1e305 without a
/// fault), from a controller file, a checkpoint and `w0` alike; nothing changes on error.
#[test]
fn loaded_weights_must_be_within_the_weight_bounds() {
    let bytes = spec_bytes();
    let good = Controller::from_bytes(&bytes).unwrap();
    let w = good.initial_weights().to_vec();
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let refused = |r: Result<Controller, FormatError>, which: &str| match r {
        Err(FormatError::Config(ConfigError::WeightNorm { bound, .. })) => {
            assert_eq!(bound, which)
        }
        other => panic!("{which}: {other:?}"),
    };
    // A controller file whose w is 1e300 times the good one (re-written, so well formed).
    let c = Container::parse(&bytes).unwrap();
    let mut f = Writer::new(KIND_CONTROLLER);
    for e in c.entries() {
        let dims = e.shape().dims().to_vec();
        match (e.name(), e.dtype()) {
            ("w", _) => f.f64("w", &dims, &w.iter().map(|v| 1e300 * v).collect::<Vec<_>>()),
            (n, Dtype::F64) => f.f64(n, &dims, &e.f64_values().unwrap()),
            (n, Dtype::I64) => f.i64(n, e.i64_values().unwrap()[0]),
            (n, Dtype::Text) => f.text(n, e.text().unwrap()),
        };
    }
    let absurd = f.finish();
    refused(Controller::from_bytes(&absurd), "Limits::max_w_norm");
    let msg = Controller::from_bytes(&absurd).unwrap_err().to_string();
    // The norm is scaled, so finite weights near f64::MAX are not reported as infinite.
    assert!(
        msg.contains("||w||_2 = ") && !msg.contains("inf ") && msg.contains("1e12"),
        "{msg}"
    );
    // The bound is inclusive, and it is the one given.
    let at = Limits {
        max_w_norm: 1e300 * norm(&w) * 1.001,
        ..Limits::DEFAULT
    };
    assert!(Controller::from_bytes_with(&absurd, &at).is_ok());
    // A checkpoint of such weights, alone and into a controller.
    let mut ctl = good.clone();
    let n_regressor = ctl.config().n_regressor();
    let cp = |weights: Vec<f64>| {
        file::checkpoint_bytes(&Checkpoint {
            weights,
            n_regressor,
            n_act: 2,
            samples: 0,
            faults_latched: 0,
            controller_crc: 0,
        })
    };
    let big = cp(w.iter().map(|v| 1e300 * v).collect());
    assert!(matches!(
        file::load_checkpoint(&big),
        Err(FormatError::Config(ConfigError::WeightNorm { .. }))
    ));
    let before = ctl.state().weights().to_vec();
    assert!(ctl.restore(&big).is_err());
    assert_eq!(
        ctl.state().weights(),
        &before[..],
        "nothing changes on error"
    );
    // With the guard's w_norm_max: weights of norm 0.625 exactly (dyadic) are within 0.625
    // and beyond the next float below, from w0, a file and a checkpoint.
    let mut w5 = vec![0.0; w.len()];
    w5[1] = 0.375;
    w5[3] = -0.5;
    let guard = |m: f64| GuardConfig {
        w_norm_max: m,
        ..GuardConfig::default()
    };
    let spec = good.spec().clone();
    let at = Controller::new(spec.clone(), guard(0.625), Some(&w5), None).unwrap();
    assert!(Controller::from_bytes(&at.to_bytes()).is_ok());
    let below = 0.625f64.next_down();
    refused(
        Controller::new(spec.clone(), guard(below), Some(&w5), None),
        "the guard's w_norm_max",
    );
    let mut tight = Controller::new(spec, guard(below), None, None).unwrap();
    refused(
        Controller::from_bytes(&tight.file_bytes(&w5, |_| {})),
        "the guard's w_norm_max",
    );
    let small = cp(w5.clone());
    assert!(file::load_checkpoint(&small).is_ok());
    match tight.restore(&small) {
        Err(FormatError::Config(ConfigError::WeightNorm { bound, norm, .. })) => {
            assert_eq!((bound, norm), ("the guard's w_norm_max", 0.625))
        }
        other => panic!("{other:?}"),
    }
    let mut loose = Controller::new(good.spec().clone(), guard(0.625), None, None).unwrap();
    loose.restore(&small).unwrap();
    assert_eq!(loose.state().weights(), &w5[..]);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        prop_assert!(Container::parse(&bytes).is_err());
        prop_assert!(Controller::from_bytes(&bytes).is_err());
        prop_assert!(file::load_checkpoint(&bytes).is_err());
    }

    /// Arbitrary entry tables behind a valid header and checksum: the parser refuses or
    /// accepts without panicking, and the loaders never panic on what it accepts.
    #[test]
    fn resealed_garbage_never_panics(body in proptest::collection::vec(any::<u8>(), 0..400)) {
        let f = seal(body);
        if let Ok(c) = Container::parse(&f) {
            for e in c.entries() {
                let _ = (e.f64_values(), e.i64_values(), e.text());
            }
        }
        let _ = Controller::from_bytes(&f);
        let _ = file::load_checkpoint(&f);
    }

    /// Truncations and single bit flips of a valid controller file are refused.
    #[test]
    fn damaged_controller_files_are_refused(cut in 0usize..100_000, bit in 0usize..1_000_000) {
        let good = spec_bytes();
        prop_assert!(Controller::from_bytes(&good[..cut % good.len()]).is_err());
        let mut flipped = good.clone();
        let i = bit % (8 * good.len());
        flipped[i / 8] ^= 1 << (i % 8);
        prop_assert!(Controller::from_bytes(&flipped).is_err());
    }

    /// Valid files with their body mutated and re-sealed (so only the entry checks stand
    /// between the bytes and the controller) never panic the loader.
    #[test]
    fn mutated_resealed_controller_files_never_panic(
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8)
    ) {
        let good = spec_bytes();
        let mut body = good[..good.len() - TRAILER_LEN].to_vec();
        for (at, v) in edits {
            let i = HEADER_LEN + at % (body.len() - HEADER_LEN);
            body[i] = v;
        }
        let _ = Controller::from_bytes(&seal(body));
    }
}
