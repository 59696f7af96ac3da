//! The controller's specification, described once: every entry a controller file holds, as
//! the bindings accept it (Python keywords, the C builder) and as docs/export-format.md and
//! the `.pyi` stubs list it (tests check each against [`ControllerSpec::fields`]).
//!
//! A spec is the controller-level part (sizes, step size, feedback) plus the spec of its
//! feedforward basis ([`super::basis`]) and of its update algorithm ([`super::update`]),
//! each read from and written to the container by the file that implements it.

use alloc::vec::Vec;

use super::basis::BasisSpec;
use super::update::{UpdateCtx, UpdateSpec};
use crate::container::{Container, FormatError, Limit, Limits, Writer};

mod builder;
pub use builder::SpecBuilder;

/// How an entry is stored, and so how a binding converts its argument.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SpecKind {
    /// A count (`i64` scalar; Python int; C `size_t`).
    Count,
    /// A float (`f64` scalar).
    Scalar,
    /// A float array of the documented shape (row-major).
    Array,
    /// A list of float arrays, stored as entries `<name>.0`, `<name>.1`, ...
    ArrayList,
    /// UTF-8 text.
    Text,
}

impl SpecKind {
    /// Its name in the bindings' tables: `"count"`, `"scalar"`, `"array"`, `"array list"`,
    /// `"text"`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Count => "count",
            Self::Scalar => "scalar",
            Self::Array => "array",
            Self::ArrayList => "array list",
            Self::Text => "text",
        }
    }
}

/// Whose entry a [`SpecField`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Owner {
    /// The controller's own ([`FIELDS`]).
    Controller,
    /// The feedforward basis of this name.
    Basis(&'static str),
    /// The update algorithm of this name.
    Update(&'static str),
}

/// One entry of the specification.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SpecField {
    /// Entry name (Python keyword, file entry).
    pub name: &'static str,
    /// How it is stored.
    pub kind: SpecKind,
    /// Its shape in terms of the sizes, e.g. `"(n_sections, 6)"`.
    pub shape: &'static str,
    /// Whether it may be left out, and what that means.
    pub optional: Option<&'static str>,
    /// What it is.
    pub doc: &'static str,
}

/// Sizes of a controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Dims {
    /// Reference sensors `a0` (floor accelerometers; 6 in the paper).
    pub n_ref: usize,
    /// Error sensors `a1` (platform accelerometers).
    pub n_sens: usize,
    /// Actuators `u`.
    pub n_act: usize,
}

/// Row-major matrices of a state-space system, owned.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Matrices {
    /// Number of states `n`.
    pub n_states: usize,
    /// `A` (n, n).
    pub a: Vec<f64>,
    /// `B` (n, p).
    pub b: Vec<f64>,
    /// `C` (q, n).
    pub c: Vec<f64>,
    /// `D` (q, p).
    pub d: Vec<f64>,
}

/// Skyhook feedback (eq. (5)): `u_FB = fb_gain @ bank(fb_sos)(a1)`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FeedbackSpec {
    /// Cascade per sensor channel; empty is a pure gain.
    pub fb_sos: Vec<[f64; 6]>,
    /// `n_act x n_sens` row-major; `None` is the identity (needs `n_act == n_sens`).
    pub fb_gain: Option<Vec<f64>>,
}

impl FeedbackSpec {
    /// Feedback from its optional parts: both absent is no feedback; a cascade alone has the
    /// identity gain, a gain alone no cascade.
    pub fn from_parts(fb_sos: Option<Vec<[f64; 6]>>, fb_gain: Option<Vec<f64>>) -> Option<Self> {
        match (fb_sos, fb_gain) {
            (None, None) => None,
            (sos, gain) => Some(Self {
                fb_sos: sos.unwrap_or_default(),
                fb_gain: gain,
            }),
        }
    }
}

/// Everything [`super::SelfTuningConfig::new`] validates, owned, as a controller file holds
/// it (without the weights, the guard and the sample rate, which the deployable
/// [`super::controller::Controller`] adds). Sections are scipy's rows
/// `[b0, b1, b2, 1, a1, a2]`, matrices row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerSpec {
    /// Sizes.
    pub dims: Dims,
    /// The feedforward basis and its coefficients.
    pub basis: BasisSpec,
    /// The update algorithm and its filters.
    pub update: UpdateSpec,
    /// Optional feedback, subtracted from the feedforward.
    pub feedback: Option<FeedbackSpec>,
    /// Normalized step of eq. (45), in (0, 2).
    pub mu_bar: f64,
    /// Regularization of eq. (45), > 0.
    pub eps: f64,
}

/// Controller-level entries.
pub const FIELDS: &[SpecField] = &[
    SpecField {
        name: "n_ref",
        kind: SpecKind::Count,
        shape: "()",
        optional: None,
        doc: "reference sensors a0 (floor), 1..=64",
    },
    SpecField {
        name: "n_sens",
        kind: SpecKind::Count,
        shape: "()",
        optional: None,
        doc: "error sensors a1 (platform), 1..=64",
    },
    SpecField {
        name: "n_act",
        kind: SpecKind::Count,
        shape: "()",
        optional: None,
        doc: "actuators u, 1..=64",
    },
    SpecField {
        name: "basis",
        kind: SpecKind::Text,
        shape: "()",
        optional: Some("generalized_fir"),
        doc: "the feedforward basis",
    },
    SpecField {
        name: "update",
        kind: SpecKind::Text,
        shape: "()",
        optional: Some("felms"),
        doc: "the update algorithm",
    },
    SpecField {
        name: "fb_sos",
        kind: SpecKind::Array,
        shape: "(n_sections, 6)",
        optional: Some("no cascade (a pure gain fb_gain); both absent: no feedback"),
        doc: "skyhook cascade applied to every a1 channel, eq. (5)",
    },
    SpecField {
        name: "fb_gain",
        kind: SpecKind::Array,
        shape: "(n_act, n_sens)",
        optional: Some("the identity when fb_sos is given (n_act == n_sens)"),
        doc: "feedback gain (R1^-1 for the paper)",
    },
    SpecField {
        name: "mu_bar",
        kind: SpecKind::Scalar,
        shape: "()",
        optional: None,
        doc: "normalized step of eq. (45), in (0, 2)",
    },
    SpecField {
        name: "eps",
        kind: SpecKind::Scalar,
        shape: "()",
        optional: None,
        doc: "regularization of eq. (45), > 0",
    },
];

/// Sections `(ANY, 6)` of entry `name`, within the container's limits.
pub(crate) fn read_sos(
    c: &Container<'_>,
    name: &'static str,
) -> Result<Vec<[f64; 6]>, FormatError> {
    c.sos(name)
}

/// Write sections as an `(n, 6)` entry.
pub(crate) fn write_sos(f: &mut Writer, name: &str, sos: &[[f64; 6]]) {
    f.f64(name, &[sos.len() as u64, 6], sos.as_flattened());
}

/// A text entry, if present; it must be UTF-8.
pub(crate) fn read_text<'a>(
    c: &Container<'a>,
    name: &'static str,
) -> Result<Option<&'a str>, FormatError> {
    match c.get(name) {
        None => Ok(None),
        Some(e) => e.text().map(Some).ok_or(FormatError::Value {
            name,
            need: "UTF-8 text",
        }),
    }
}

impl ControllerSpec {
    /// Every entry of a controller's spec: the controller-level ones, then each basis's and
    /// each update algorithm's (the bindings and the docs are checked against this).
    pub fn fields() -> impl Iterator<Item = &'static SpecField> {
        FIELDS
            .iter()
            .chain(BasisSpec::FIELDS.iter().flat_map(|f| f.iter()))
            .chain(UpdateSpec::FIELDS.iter().flat_map(|f| f.iter()))
    }

    /// [`Self::fields`] with their owners, an entry shared by several algorithms once for
    /// each.
    pub fn fields_by_owner() -> impl Iterator<Item = (Owner, &'static SpecField)> {
        let basis = BasisSpec::NAMES.iter().zip(BasisSpec::FIELDS);
        let update = UpdateSpec::NAMES.iter().zip(UpdateSpec::FIELDS);
        FIELDS
            .iter()
            .map(|f| (Owner::Controller, f))
            .chain(basis.flat_map(|(n, fs)| fs.iter().map(|f| (Owner::Basis(n), f))))
            .chain(update.flat_map(|(n, fs)| fs.iter().map(|f| (Owner::Update(n), f))))
    }

    /// Read the spec's entries from a controller file; entries of other algorithms and
    /// unknown entries are ignored (the weights, the guard and `meta.*` are read by
    /// [`super::controller::Controller`]).
    pub fn read(c: &Container<'_>) -> Result<Self, FormatError> {
        let dims = Dims {
            n_ref: c.channels("n_ref")?,
            n_sens: c.channels("n_sens")?,
            n_act: c.channels("n_act")?,
        };
        let basis = BasisSpec::read(read_text(c, "basis")?, c, dims)?;
        let update = UpdateSpec::read(read_text(c, "update")?, c, dims)?;
        let fb_sos = match c.get("fb_sos") {
            Some(_) => Some(read_sos(c, "fb_sos")?),
            None => None,
        };
        let fb_gain = match c.get("fb_gain") {
            Some(_) => Some(
                c.f64_array("fb_gain", &[dims.n_act as u64, dims.n_sens as u64])?
                    .0,
            ),
            None => None,
        };
        let feedback = FeedbackSpec::from_parts(fb_sos, fb_gain);
        Ok(Self {
            dims,
            basis,
            update,
            feedback,
            mu_bar: c.f64_scalar("mu_bar")?,
            eps: c.f64_scalar("eps")?,
        })
    }

    /// The paper's structure: the generalized FIR basis (`h_sos`, `beta` of eqs. (16)-(17),
    /// (46)) tuned by filtered-error LMS (`n_sos` of eq. (48), the error filter's banks and
    /// mixing system of eq. (31)).
    #[allow(clippy::too_many_arguments)]
    pub fn generalized_fir_felms(
        dims: Dims,
        h_sos: Vec<[f64; 6]>,
        beta: f64,
        n_sos: Vec<[f64; 6]>,
        deriv_sos: Vec<Vec<[f64; 6]>>,
        mixing: Matrices,
        feedback: Option<FeedbackSpec>,
        mu_bar: f64,
        eps: f64,
    ) -> Self {
        use super::{felms::FeLmsSpec, generalized_fir::GeneralizedFirSpec};
        Self {
            dims,
            basis: BasisSpec::GeneralizedFir(GeneralizedFirSpec { h_sos, beta }),
            update: UpdateSpec::FeLms(FeLmsSpec {
                n_sos,
                deriv_sos,
                deriv_taps: None,
                mixing,
            }),
            feedback,
            mu_bar,
            eps,
        }
    }

    /// Refuse a spec whose run-time state would exceed `limits.max_state_values` (the
    /// weights, their snapshots, every filter state and scratch vector).
    pub fn check_state_size(&self, limits: &Limits) -> Result<(), FormatError> {
        let total = self.state_values(limits)?;
        limits.check(Limit::StateValues, "controller state", total)?;
        Ok(())
    }

    /// The run-time state values of one controller of this spec, an upper bound from the
    /// declared sizes (saturating), for [`Self::check_state_size`] and for the lanes, which
    /// hold one per lane.
    pub fn state_values(&self, limits: &Limits) -> Result<u64, FormatError> {
        let d = self.dims;
        let n_regressor = limits.check(
            Limit::StateValues,
            "the regressor",
            self.basis.n_regressor(d),
        )?;
        let weights = limits.product("weights", &[d.n_act as u64, n_regressor])?;
        let ctx = UpdateCtx {
            dims: d,
            n_regressor: n_regressor as usize,
            // the states of no structure, the most any form holds
            delay_line: None,
        };
        Ok(self
            .basis
            .state_values(d)
            .saturating_add(self.update.state_values(ctx))
            .saturating_add(weights.saturating_mul(5)))
    }

    /// Write the spec's entries. The basis and update names are written only when they
    /// are not the defaults, so that a default controller's file is read by every version
    /// of the format.
    pub fn write(&self, f: &mut Writer) {
        let d = self.dims;
        f.i64("n_ref", d.n_ref as i64)
            .i64("n_sens", d.n_sens as i64)
            .i64("n_act", d.n_act as i64)
            .f64("mu_bar", &[], &[self.mu_bar])
            .f64("eps", &[], &[self.eps]);
        if self.basis.name() != BasisSpec::NAMES[0] {
            f.text("basis", self.basis.name());
        }
        if self.update.name() != UpdateSpec::NAMES[0] {
            f.text("update", self.update.name());
        }
        self.basis.write(f, d);
        self.update.write(f, d);
        if let Some(fb) = &self.feedback {
            if !fb.fb_sos.is_empty() {
                write_sos(f, "fb_sos", &fb.fb_sos);
            }
            if let Some(g) = &fb.fb_gain {
                f.f64("fb_gain", &[d.n_act as u64, d.n_sens as u64], g);
            }
        }
    }
}
