//! Two-parameter Kautz functions: two orthonormal functions per complex pole pair
//! `beta, conj(beta)`, chained through all-pass sections so that the functions of
//! different pairs are orthonormal too (Wahlberg's construction, with the pairs free). For
//! a lightly damped target a pole pair at its resonance captures it with two weights per
//! channel.
//!
//! With `b = 2 Re(beta) / (1 + |beta|^2)`, `c = -|beta|^2` and the denominator
//! `D(z) = 1 - 2 Re(beta) z^-1 + |beta|^2 z^-2`, pair `j` gives
//! `Psi_{2j}(z) = sqrt(1 - c^2) (1 - b z^-1) / D_j(z) G_{<j}(z)` and
//! `Psi_{2j+1}(z) = sqrt((1 - c^2)(1 - b^2)) z^-1 / D_j(z) G_{<j}(z)`, where `G_{<j}` is the
//! product of the all-pass sections `G_i(z) = z^-2 D_i(z^-1) / D_i(z)` of the pairs before.
//! (These are Wahlberg's functions times `z`: the same inner products, with a direct term
//! so that `u_FF(k)` sees `a0(k)`.)

use alloc::{vec, vec::Vec};

use super::basis::Basis;
use super::spec::{Dims, SpecField, SpecKind};
use crate::container::{Container, FormatError, Limit, Shape, Writer};
use crate::ConfigError;

/// One pole pair's coefficients.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pair {
    /// `D(z) = 1 + d1 z^-1 + d2 z^-2`.
    d1: f64,
    d2: f64,
    b: f64,
    /// `sqrt(1 - c^2)` and `sqrt((1 - c^2)(1 - b^2))`.
    g1: f64,
    g2: f64,
}

/// `psi(k)` per reference channel `r`: `psi[r 2P + 2j]` and `psi[r 2P + 2j + 1]` are the
/// two functions of pair `j` applied to `a0_r` (`P` pairs, `2 P n_ref` entries); `u_FF(k) =
/// W psi(k)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Kautz {
    pairs: Vec<Pair>,
}

/// The coefficients of a [`Kautz`] basis as a file holds them.
#[derive(Debug, Clone, PartialEq)]
pub struct KautzSpec {
    /// One pole `beta` of each pair as `[re, im]` (`kautz_poles`, `(n_pairs, 2)`); its
    /// conjugate is the other. `|beta| < 1`; `im = 0` is a double real pole.
    pub poles: Vec<[f64; 2]>,
}

/// `[v(k-1), v(k-2)]` of each pair's denominator, per channel (channel-major).
#[derive(Debug, Clone, PartialEq)]
pub struct KautzState {
    v: Vec<[f64; 2]>,
}

impl Kautz {
    /// Pole pairs.
    pub fn n_pairs(&self) -> usize {
        self.pairs.len()
    }
}

impl Basis for Kautz {
    type Spec = KautzSpec;
    type State = KautzState;
    const NAME: &'static str = "kautz";
    const FIELDS: &'static [SpecField] = &[SpecField {
        name: "kautz_poles",
        kind: SpecKind::Array,
        shape: "(n_pairs, 2)",
        optional: None,
        doc: "one discrete pole [re, im] of each pair (the other is its conjugate), |pole| < 1; \
              two functions per pair: psi[r 2 n_pairs + 2 j + {0, 1}]",
    }];

    fn read(c: &Container<'_>, _: Dims) -> Result<Self::Spec, FormatError> {
        let declared = c
            .get("kautz_poles")
            .map_or(0, |e| e.shape().dims().first().copied().unwrap_or(0));
        // A pair is one second-order section of the chain.
        c.limits().check(Limit::Sections, "kautz_poles", declared)?;
        let (v, _) = c.f64_array("kautz_poles", &[Shape::ANY, 2])?;
        Ok(KautzSpec {
            poles: v.as_chunks::<2>().0.to_vec(),
        })
    }

    fn write(spec: &Self::Spec, f: &mut Writer, _: Dims) {
        f.f64(
            "kautz_poles",
            &[spec.poles.len() as u64, 2],
            spec.poles.as_flattened(),
        );
    }

    fn state_values(spec: &Self::Spec, dims: Dims) -> u64 {
        (spec.poles.len() as u64).saturating_mul(2 * dims.n_ref as u64)
    }

    fn regressor_len(spec: &Self::Spec, dims: Dims) -> u64 {
        (spec.poles.len() as u64).saturating_mul(2 * dims.n_ref as u64)
    }

    fn build(spec: &Self::Spec, _: Dims) -> Result<Self, ConfigError> {
        if spec.poles.is_empty() {
            return Err(ConfigError::Empty {
                what: "kautz_poles",
            });
        }
        let flat = spec.poles.as_flattened();
        if let Some(index) = crate::first_non_finite(flat) {
            return Err(ConfigError::NonFinite {
                what: "kautz_poles",
                index,
            });
        }
        let mut pairs = Vec::with_capacity(spec.poles.len());
        for (i, &[re, im]) in spec.poles.iter().enumerate() {
            let r2 = re * re + im * im;
            if r2 >= 1.0 {
                return Err(ConfigError::OutOfRange {
                    what: "kautz_poles",
                    index: 2 * i,
                    got: libm::sqrt(r2),
                    need: "a pole [re, im] whose radius (the value given) is below 1",
                });
            }
            let (b, c) = (2.0 * re / (1.0 + r2), -r2);
            pairs.push(Pair {
                d1: -2.0 * re,
                d2: r2,
                b,
                g1: libm::sqrt(1.0 - c * c),
                g2: libm::sqrt((1.0 - c * c) * (1.0 - b * b)),
            });
        }
        Ok(Self { pairs })
    }

    fn n_regressor(&self, dims: Dims) -> usize {
        2 * self.pairs.len() * dims.n_ref
    }

    fn new_state(&self, dims: Dims) -> Self::State {
        KautzState {
            v: vec![[0.0; 2]; self.pairs.len() * dims.n_ref],
        }
    }

    fn reset(state: &mut Self::State) {
        state.v.fill([0.0; 2]);
    }

    /// Per channel, pair after pair: `v = x / D(q)`, the two functions from `v`, and the
    /// all-pass output `G x` as the next pair's input.
    #[inline]
    fn regressor(&self, state: &mut Self::State, a0: &[f64], psi: &mut [f64]) {
        let np = self.pairs.len();
        debug_assert_eq!(psi.len(), 2 * np * a0.len());
        for ((zs, out), &x0) in state
            .v
            .chunks_exact_mut(np)
            .zip(psi.chunks_exact_mut(2 * np))
            .zip(a0)
        {
            let mut x = x0;
            for ((p, z), o) in self.pairs.iter().zip(zs).zip(out.chunks_exact_mut(2)) {
                let [v1, v2] = *z;
                let v = x - p.d1 * v1 - p.d2 * v2;
                o[0] = p.g1 * (v - p.b * v1);
                o[1] = p.g2 * v1;
                x = p.d2 * v + p.d1 * v1 + v2;
                *z = [v, v1];
            }
        }
    }

    /// `u_FF = W psi`.
    #[inline]
    fn output(&self, _: &mut Self::State, w: &[f64], psi: &[f64], u_ff: &mut [f64]) {
        super::mat_vec(w, psi, u_ff);
    }

    fn macs(&self, dims: Dims) -> usize {
        let np = self.pairs.len();
        dims.n_ref * 7 * np + dims.n_act * 2 * np * dims.n_ref
    }
}
