//! Laguerre functions of one real pole `p`: `L_1(z) = sqrt(1 - p^2) / (1 - p z^-1)`,
//! `L_i = L_{i-1} (z^-1 - p) / (1 - p z^-1)`, orthonormal in l2. A pole near the
//! dominant dynamics of the feedforward's target makes a few functions enough where a
//! tapped-delay FIR needs hundreds of taps.

use alloc::{vec, vec::Vec};

use super::basis::Basis;
use super::spec::{Dims, SpecField, SpecKind};
use crate::container::{Container, FormatError, Limit, Writer};
use crate::ConfigError;

/// `psi(k)` per reference channel `r`: `psi[r L + i] = L_{i+1}(q) a0_r(k)`, `i = 0..L`, and
/// `u_FF(k) = W psi(k)` (`n_ref L` entries).
#[derive(Debug, Clone, PartialEq)]
pub struct Laguerre {
    pole: f64,
    /// `sqrt(1 - p^2)`.
    gain: f64,
    order: usize,
}

/// The coefficients of a [`Laguerre`] basis as a file holds them.
#[derive(Debug, Clone, PartialEq)]
pub struct LaguerreSpec {
    /// The real pole `p` (`laguerre_pole`), in (-1, 1).
    pub pole: f64,
    /// Functions `L` per reference channel (`laguerre_order`), at least 1.
    pub order: u64,
}

/// Each function's last output, laid out as `psi`.
#[derive(Debug, Clone, PartialEq)]
pub struct LaguerreState {
    prev: Vec<f64>,
}

impl Laguerre {
    /// The pole `p`.
    pub fn pole(&self) -> f64 {
        self.pole
    }

    /// Functions per reference channel.
    pub fn order(&self) -> usize {
        self.order
    }
}

impl Basis for Laguerre {
    type Spec = LaguerreSpec;
    type State = LaguerreState;
    const NAME: &'static str = "laguerre";
    const FIELDS: &'static [SpecField] = &[
        SpecField {
            name: "laguerre_pole",
            kind: SpecKind::Scalar,
            shape: "()",
            optional: None,
            doc: "the real discrete pole p of every Laguerre function, in (-1, 1)",
        },
        SpecField {
            name: "laguerre_order",
            kind: SpecKind::Count,
            shape: "()",
            optional: None,
            doc: "Laguerre functions L per reference channel, >= 1: psi[r L + i] = L_{i+1}(q) a0_r",
        },
    ];

    fn read(c: &Container<'_>, _: Dims) -> Result<Self::Spec, FormatError> {
        let order = c.count("laguerre_order", u64::MAX)?;
        c.limits().check(Limit::Elements, "laguerre_order", order)?;
        Ok(LaguerreSpec {
            pole: c.f64_scalar("laguerre_pole")?,
            order,
        })
    }

    fn write(spec: &Self::Spec, f: &mut Writer, _: Dims) {
        f.f64("laguerre_pole", &[], &[spec.pole]).i64(
            "laguerre_order",
            i64::try_from(spec.order).unwrap_or(i64::MAX),
        );
    }

    fn state_values(spec: &Self::Spec, dims: Dims) -> u64 {
        spec.order.saturating_mul(dims.n_ref as u64)
    }

    fn regressor_len(spec: &Self::Spec, dims: Dims) -> u64 {
        spec.order.saturating_mul(dims.n_ref as u64)
    }

    fn build(spec: &Self::Spec, dims: Dims) -> Result<Self, ConfigError> {
        if spec.order == 0 {
            return Err(ConfigError::Empty {
                what: "laguerre_order",
            });
        }
        let p = spec.pole;
        if !p.is_finite() {
            return Err(ConfigError::NonFinite {
                what: "laguerre_pole",
                index: 0,
            });
        }
        if p.abs() >= 1.0 {
            return Err(ConfigError::OutOfRange {
                what: "laguerre_pole",
                index: 0,
                got: p,
                need: "inside the unit circle, -1 < p < 1 (a discrete pole)",
            });
        }
        let order = usize::try_from(spec.order)
            .ok()
            .filter(|l| l.checked_mul(dims.n_ref).is_some())
            .ok_or(ConfigError::OutOfRange {
                what: "laguerre_order",
                index: 0,
                got: spec.order as f64,
                need: "small enough that n_ref * laguerre_order values fit in memory",
            })?;
        Ok(Self {
            pole: p,
            gain: libm::sqrt(1.0 - p * p),
            order,
        })
    }

    fn n_regressor(&self, dims: Dims) -> usize {
        self.order * dims.n_ref
    }

    fn new_state(&self, dims: Dims) -> Self::State {
        LaguerreState {
            prev: vec![0.0; self.order * dims.n_ref],
        }
    }

    fn reset(state: &mut Self::State) {
        state.prev.fill(0.0);
    }

    /// `l_1(k) = p l_1(k-1) + sqrt(1 - p^2) a0(k)` and the all-pass chain
    /// `l_i(k) = p l_i(k-1) + l_{i-1}(k-1) - p l_{i-1}(k)`.
    #[inline]
    fn regressor(&self, state: &mut Self::State, a0: &[f64], psi: &mut [f64]) {
        let (l, p) = (self.order, self.pole);
        debug_assert_eq!(psi.len(), l * a0.len());
        for ((prev, out), &x) in state
            .prev
            .chunks_exact_mut(l)
            .zip(psi.chunks_exact_mut(l))
            .zip(a0)
        {
            let mut below_old = prev[0];
            let mut below = p * below_old + self.gain * x;
            out[0] = below;
            prev[0] = below;
            for (o, s) in out[1..].iter_mut().zip(prev[1..].iter_mut()) {
                let old = *s;
                let v = p * old + below_old - p * below;
                *o = v;
                *s = v;
                (below_old, below) = (old, v);
            }
        }
    }

    /// `u_FF = W psi`.
    #[inline]
    fn output(&self, _: &mut Self::State, w: &[f64], psi: &[f64], u_ff: &mut [f64]) {
        super::mat_vec(w, psi, u_ff);
    }

    fn macs(&self, dims: Dims) -> usize {
        dims.n_ref * (2 + 2 * (self.order - 1)) + dims.n_act * self.order * dims.n_ref
    }
}
