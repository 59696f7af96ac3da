//! The feedforward bases against their definitions: orthonormal impulse responses, the
//! tapped-delay FIR against a direct convolution, transfer functions against cascades of
//! their sections, file round trips and refused parameters.

use super::*;
use crate::container::{Container, Limit, Limits, Writer, KIND_CONTROLLER};
use crate::selftuning::basis::{Basis, BasisSpec};
use crate::selftuning::controller::Controller;
use crate::selftuning::kautz::{Kautz, KautzSpec};
use crate::selftuning::laguerre::{Laguerre, LaguerreSpec};
use crate::selftuning::tapped_delay::{TappedDelay, TappedDelaySpec};
use crate::{FormatError, GuardConfig};

const SISO: Dims = Dims {
    n_ref: 1,
    n_sens: 1,
    n_act: 1,
};

/// `psi(k)` of a basis for the input `x`, one row per sample.
fn responses<B: Basis>(b: &B, dims: Dims, x: &[f64]) -> Vec<Vec<f64>> {
    let n = b.n_regressor(dims);
    let mut st = b.new_state(dims);
    let mut psi = vec![0.0; n];
    x.chunks_exact(dims.n_ref)
        .map(|a0| {
            b.regressor(&mut st, a0, &mut psi);
            psi.clone()
        })
        .collect()
}

fn impulse(n: usize) -> Vec<f64> {
    let mut x = vec![0.0; n];
    x[0] = 1.0;
    x
}

/// `sum_k psi_i(k) psi_j(k)` of the impulse responses over `horizon` samples, minus the
/// identity: its largest entry.
fn gram_error<B: Basis>(b: &B, horizon: usize) -> f64 {
    let rows = responses(b, SISO, &impulse(horizon));
    let n = rows[0].len();
    let mut worst: f64 = 0.0;
    for i in 0..n {
        for j in 0..n {
            let g: f64 = rows.iter().map(|r| r[i] * r[j]).sum();
            worst = worst.max((g - if i == j { 1.0 } else { 0.0 }).abs());
        }
    }
    worst
}

fn laguerre(pole: f64, order: u64) -> Laguerre {
    Laguerre::build(&LaguerreSpec { pole, order }, SISO).unwrap()
}

/// Pole pairs `[re, im]` from radius and angle.
fn polar(p: &[(f64, f64)]) -> Vec<[f64; 2]> {
    p.iter().map(|&(r, a)| [r * a.cos(), r * a.sin()]).collect()
}

fn kautz(poles: Vec<[f64; 2]>) -> Kautz {
    Kautz::build(&KautzSpec { poles }, SISO).unwrap()
}

#[test]
fn laguerre_functions_are_orthonormal() {
    for (pole, order) in [(0.8, 8), (-0.5, 5), (0.0, 3), (0.95, 4)] {
        let e = gram_error(&laguerre(pole, order), 4000);
        assert!(
            e < 1e-9,
            "p = {pole}, L = {order}: Gram off the identity by {e}"
        );
    }
}

#[test]
fn kautz_functions_are_orthonormal() {
    for poles in [
        polar(&[(0.9, 0.3)]),
        polar(&[(0.7, 0.5), (0.9, 1.2), (0.5, 0.0), (0.6, 2.8)]),
        polar(&[(0.8, 0.4), (0.8, 0.4), (0.8, 0.4)]),
    ] {
        let e = gram_error(&kautz(poles.clone()), 4000);
        assert!(e < 1e-9, "{poles:?}: Gram off the identity by {e}");
    }
}

#[test]
fn laguerre_is_its_transfer_functions() {
    // L_i as a cascade of sections: [g, 0, 0, 1, -p, 0] and i - 1 all-pass sections.
    let (p, order): (f64, usize) = (0.7, 5);
    let g = (1.0 - p * p).sqrt();
    let x = test_noise(1, 300);
    let got = responses(&laguerre(p, order as u64), SISO, &x);
    let allpass = [-p, 1.0, 0.0, 1.0, -p, 0.0];
    for i in 0..order {
        let mut sos = vec![[g, 0.0, 0.0, 1.0, -p, 0.0]];
        sos.extend(core::iter::repeat_n(allpass, i));
        let c = Cascade::from_sos(&sos).unwrap();
        let mut z = c.new_state(1);
        for (k, row) in got.iter().enumerate() {
            let want = c.process(&mut z, x[k]);
            assert!((row[i] - want).abs() < 1e-12, "L_{}({k})", i + 1);
        }
    }
    // L_1's impulse response in closed form.
    let h = responses(&laguerre(p, 1), SISO, &impulse(20));
    for (k, row) in h.iter().enumerate() {
        assert!((row[0] - g * p.powi(k as i32)).abs() < 1e-15);
    }
}

#[test]
fn kautz_is_its_transfer_functions() {
    let poles = polar(&[(0.8, 0.6), (0.6, 1.9)]);
    let x = test_noise(2, 300);
    let got = responses(&kautz(poles.clone()), SISO, &x);
    let mut allpass = Vec::new();
    for (j, &[re, im]) in poles.iter().enumerate() {
        let r2 = re * re + im * im;
        let (b, c) = (2.0 * re / (1.0 + r2), -r2);
        let (g1, g2) = ((1.0 - c * c).sqrt(), ((1.0 - c * c) * (1.0 - b * b)).sqrt());
        let (d1, d2) = (-2.0 * re, r2);
        for (f, num) in [[g1, -g1 * b, 0.0], [0.0, g2, 0.0]].iter().enumerate() {
            let mut sos = allpass.clone();
            sos.push([num[0], num[1], num[2], 1.0, d1, d2]);
            let casc = Cascade::from_sos(&sos).unwrap();
            let mut z = casc.new_state(1);
            for (k, row) in got.iter().enumerate() {
                let want = casc.process(&mut z, x[k]);
                assert!(
                    (row[2 * j + f] - want).abs() < 1e-12,
                    "pair {j} function {f} at {k}"
                );
            }
        }
        allpass.push([d2, d1, 1.0, 1.0, d1, d2]);
    }
}

#[test]
fn tapped_delay_is_a_direct_convolution() {
    let dims = Dims {
        n_ref: 2,
        n_sens: 1,
        n_act: 3,
    };
    let taps = 7;
    let b = TappedDelay::build(&TappedDelaySpec { taps: taps as u64 }, dims).unwrap();
    let nr = b.n_regressor(dims);
    assert_eq!(nr, 2 * taps);
    let w = test_noise(3, dims.n_act * nr);
    let n = 40;
    let a0 = test_noise(4, dims.n_ref * n); // frame k is a0[2k..2k + 2]
    let mut st = b.new_state(dims);
    let (mut psi, mut u) = (vec![0.0; nr], vec![0.0; dims.n_act]);
    for k in 0..n {
        b.regressor(&mut st, &a0[2 * k..2 * k + 2], &mut psi);
        b.output(&mut st, &w, &psi, &mut u);
        for (i, &ui) in u.iter().enumerate() {
            let mut want = 0.0;
            for r in 0..dims.n_ref {
                for j in 0..taps.min(k + 1) {
                    want += w[i * nr + r * taps + j] * a0[2 * (k - j) + r];
                }
            }
            assert!(
                (ui - want).abs() < 1e-13,
                "u_{i}({k}) = {ui}, direct {want}"
            );
        }
    }
    // A reset empties the delay line.
    TappedDelay::reset(&mut st);
    b.regressor(&mut st, &[1.0, 2.0], &mut psi);
    let mut want = vec![0.0; nr];
    (want[0], want[taps]) = (1.0, 2.0);
    assert_eq!(psi, want);
}

/// A FeLMS controller of `basis` with the sizes of [`mimo`].
fn spec_with(basis: BasisSpec) -> ControllerSpec {
    ControllerSpec {
        basis,
        ..mimo().spec()
    }
}

fn new_bases() -> [BasisSpec; 3] {
    [
        BasisSpec::TappedDelay(TappedDelaySpec { taps: 9 }),
        BasisSpec::Laguerre(LaguerreSpec {
            pole: 0.85,
            order: 4,
        }),
        BasisSpec::Kautz(KautzSpec {
            poles: polar(&[(0.9, 0.2), (0.7, 1.0)]),
        }),
    ]
}

#[test]
fn each_basis_survives_a_file_round_trip() {
    for (basis, nr) in new_bases().into_iter().zip([27, 12, 12]) {
        let spec = spec_with(basis.clone());
        assert_eq!(spec.basis.n_regressor(spec.dims), nr);
        let cfg = SelfTuningConfig::new(&spec).unwrap();
        assert_eq!(cfg.n_regressor() as u64, nr, "{}", basis.name());
        let w0 = test_noise(11, cfg.n_weights());
        let mut c = Controller::new(spec, GuardConfig::default(), Some(&w0), Some(6400.0)).unwrap();
        let back = Controller::from_bytes(&c.to_bytes()).unwrap();
        assert_eq!(back, c, "{}", basis.name());
        assert_eq!(back.spec().basis.name(), basis.name());
        // The same steps, and a checkpoint of the adapted weights restores.
        let mut back = back;
        let (a0, a1) = (test_noise(12, 3 * 200), test_noise(13, 2 * 200));
        let (mut u, mut v) = ([0.0; 2], [0.0; 2]);
        for k in 0..200 {
            let j = c.step(&a0[3 * k..3 * k + 3], &a1[2 * k..2 * k + 2], &mut u);
            let jb = back.step(&a0[3 * k..3 * k + 3], &a1[2 * k..2 * k + 2], &mut v);
            assert_eq!((u, j), (v, jb));
        }
        assert_ne!(c.state().weights(), &w0[..]);
        let cp = c.checkpoint();
        back.reset();
        back.restore(&cp).unwrap();
        assert_eq!(back.state().weights(), c.state().weights());
    }
}

#[test]
fn bad_basis_parameters_are_refused() {
    let lag = |pole, order| BasisSpec::Laguerre(LaguerreSpec { pole, order });
    let kz = |poles: Vec<[f64; 2]>| BasisSpec::Kautz(KautzSpec { poles });
    let cases = [
        (
            BasisSpec::TappedDelay(TappedDelaySpec { taps: 0 }),
            ConfigError::Empty { what: "fir_taps" },
        ),
        (
            lag(0.5, 0),
            ConfigError::Empty {
                what: "laguerre_order",
            },
        ),
        (
            lag(f64::NAN, 3),
            ConfigError::NonFinite {
                what: "laguerre_pole",
                index: 0,
            },
        ),
        (
            kz(vec![]),
            ConfigError::Empty {
                what: "kautz_poles",
            },
        ),
        (
            kz(vec![[0.1, 0.2], [0.3, f64::INFINITY]]),
            ConfigError::NonFinite {
                what: "kautz_poles",
                index: 3,
            },
        ),
    ];
    for (basis, want) in cases {
        assert_eq!(SelfTuningConfig::new(&spec_with(basis)).unwrap_err(), want);
    }
    for pole in [1.0, -1.0, 1.5] {
        match SelfTuningConfig::new(&spec_with(lag(pole, 3))).unwrap_err() {
            ConfigError::OutOfRange { what, got, .. } => {
                assert_eq!((what, got), ("laguerre_pole", pole));
            }
            e => panic!("{e}"),
        }
    }
    for (poles, index, radius) in [
        (vec![[0.6, 0.8]], 0, 1.0),
        (vec![[0.1, 0.2], [0.0, -1.25]], 2, 1.25),
    ] {
        let e = SelfTuningConfig::new(&spec_with(kz(poles))).unwrap_err();
        match e {
            ConfigError::OutOfRange {
                what,
                index: i,
                got,
                ..
            } => {
                assert_eq!((what, i), ("kautz_poles", index));
                assert!((got - radius).abs() < 1e-12);
            }
            e => panic!("{e}"),
        }
        assert!(
            e.to_string()
                .contains("radius (the value given) is below 1"),
            "{e}"
        );
    }
    // Within range: an inside pole builds.
    assert!(SelfTuningConfig::new(&spec_with(lag(-0.999, 3))).is_ok());
}

/// A controller file of `spec` with its entry `name` replaced by the i64 `value`.
fn with_count(spec: &ControllerSpec, name: &str, value: i64) -> Vec<u8> {
    let mut f = Writer::new(KIND_CONTROLLER);
    spec.write(&mut f);
    let bytes = f.finish();
    let c = Container::parse(&bytes).unwrap();
    let mut out = Writer::new(KIND_CONTROLLER);
    for e in c.entries() {
        if e.name() == name {
            out.i64(name, value);
        } else if let Some(t) = e.text() {
            out.text(e.name(), t);
        } else if let Some(v) = e.i64_values() {
            out.i64(e.name(), v[0]);
        } else {
            let dims = e.shape().dims().to_vec();
            out.f64(e.name(), &dims, &e.f64_values().unwrap());
        }
    }
    out.finish()
}

#[test]
fn declared_basis_sizes_are_checked_against_the_limits() {
    let spec = spec_with(BasisSpec::TappedDelay(TappedDelaySpec { taps: 9 }));
    // Taps beyond the file's elements bound: refused as they are read.
    let huge = with_count(&spec, "fir_taps", 1 << 40);
    match ControllerSpec::read(&Container::parse(&huge).unwrap()) {
        Err(FormatError::TooLarge { what, limit, .. }) => {
            assert_eq!((what, limit), ("fir_taps", Limit::Elements));
        }
        r => panic!("{r:?}"),
    }
    let negative = with_count(&spec, "fir_taps", -3);
    assert!(matches!(
        ControllerSpec::read(&Container::parse(&negative).unwrap()),
        Err(FormatError::Value {
            name: "fir_taps",
            ..
        })
    ));
    // Taps within it, but a regressor whose weights and filters exceed the state bound: the
    // size check counts the basis's regressor, before anything is built.
    let long = spec_with(BasisSpec::TappedDelay(TappedDelaySpec { taps: 1 << 20 }));
    match long.check_state_size(&Limits::DEFAULT) {
        Err(FormatError::TooLarge { limit, .. }) => assert_eq!(limit, Limit::StateValues),
        r => panic!("{r:?}"),
    }
}

#[test]
fn fxlms_state_follows_the_regressor() {
    // 6 channels of each kind, 8 sections per secondary-path element: FxLMS filters every
    // regressor entry through all 36 elements, so 1000 taps per channel (6000 regressor
    // entries) need 36 * 6000 * 17 values, within the default bound, and 1200 taps beyond.
    let (n, sections) = (6, 8);
    let fx = |taps| ControllerSpec {
        dims: Dims {
            n_ref: n,
            n_sens: n,
            n_act: n,
        },
        basis: BasisSpec::TappedDelay(TappedDelaySpec { taps }),
        update: update::UpdateSpec::FxLms(fxlms::FxLmsSpec {
            n_sections: sections,
            sec_sos: vec![0.0; n * n * sections * 6],
        }),
        feedback: None,
        mu_bar: 0.1,
        eps: 1e-3,
    };
    assert!(fx(1000).check_state_size(&Limits::DEFAULT).is_ok());
    assert!(matches!(
        fx(1200).check_state_size(&Limits::DEFAULT),
        Err(FormatError::TooLarge {
            limit: Limit::StateValues,
            ..
        })
    ));
}

#[test]
fn macs_count_each_basis() {
    let d = mimo().spec().dims; // 3 references, 2 actuators
    let cfgs = new_bases().map(|b| SelfTuningConfig::new(&spec_with(b)).unwrap());
    let [fir, lag, kz] = cfgs.each_ref().map(|c| c.basis().macs(d));
    assert_eq!(fir, 2 * 27);
    assert_eq!(lag, 3 * (2 + 2 * 3) + 2 * 12);
    assert_eq!(kz, 3 * 7 * 2 + 2 * 12);
}

#[test]
fn laguerre_of_pole_zero_is_the_tapped_delay() {
    let dims = Dims {
        n_ref: 2,
        n_sens: 1,
        n_act: 1,
    };
    let x = test_noise(5, 2 * 50);
    let fir = TappedDelay::build(&TappedDelaySpec { taps: 6 }, dims).unwrap();
    let lag = Laguerre::build(
        &LaguerreSpec {
            pole: 0.0,
            order: 6,
        },
        dims,
    )
    .unwrap();
    assert_eq!(responses(&lag, dims, &x), responses(&fir, dims, &x));
}
