use core::fmt;

use crate::container::{FormatError, Limit};
use crate::selftuning::spec::SpecKind;

/// Why a filter could not be built. Returned by constructors only, never by `process`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FilterError {
    /// A coefficient slice has the wrong length for the declared dimensions.
    DimensionMismatch {
        /// Which argument, e.g. `"b"`.
        what: &'static str,
        /// Number of values the dimensions call for.
        expected: usize,
        /// Number of values given.
        got: usize,
    },
    /// A coefficient is NaN or infinite.
    NonFinite {
        /// Which argument, e.g. `"a"`.
        what: &'static str,
        /// Flat (row-major) index of the offending value.
        index: usize,
    },
    /// A second-order section does not have `a0 == 1`.
    NotNormalized {
        /// Index of the section in the cascade.
        section: usize,
    },
    /// `A[row, col]` is nonzero off the tridiagonal, or (`|row - col| = 1`) couples a 2x2
    /// block both ways to a third state.
    NotBlockDiagonal {
        /// Row of the offending entry.
        row: usize,
        /// Column of the offending entry.
        col: usize,
    },
    /// A diagonal block of `A` has an eigenvalue on or outside the unit circle.
    UnstableBlock {
        /// First state of the block.
        state: usize,
        /// 1 or 2.
        size: usize,
        /// Trace of the block (its value for a 1x1 block).
        trace: f64,
        /// Determinant of the block (0 for a 1x1 block).
        det: f64,
    },
    /// A second-order section has a pole on or outside the unit circle.
    UnstableSection {
        /// Index of the section in the cascade.
        section: usize,
        /// Its `a1` (denominator `1 + a1 z^-1 + a2 z^-2`).
        a1: f64,
        /// Its `a2`.
        a2: f64,
    },
}

impl fmt::Display for FilterError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::DimensionMismatch {
                what,
                expected,
                got,
            } => {
                write!(f, "{what}: expected {expected} values, got {got}")
            }
            Self::NonFinite { what, index } => {
                write!(f, "{what}[{index}] (row-major) is not finite")
            }
            Self::NotNormalized { section } => {
                write!(f, "section {section}: a0 must be 1 (divide the row by a0)")
            }
            Self::NotBlockDiagonal { row, col } if row.abs_diff(col) == 1 => write!(
                f,
                "a[{row}, {col}] and a[{col}, {row}] couple a 2x2 block both ways to the next \
                 state, a coupled group of 3 or more (consecutive blocks may be coupled one \
                 way only, by a[i+1, i] or a[i, i+1] alone, e.g. a Jordan chain)"
            ),
            Self::NotBlockDiagonal { row, col } => write!(
                f,
                "a[{row}, {col}] is nonzero off the tridiagonal (a must be 1x1/2x2 diagonal \
                 blocks, consecutive ones coupled at most one way, e.g. a real modal form)"
            ),
            Self::UnstableBlock {
                state,
                size: 1,
                trace,
                ..
            } => write!(
                f,
                "a[{state}, {state}] = {trace}: pole on or outside the unit circle (need |a| < 1)"
            ),
            Self::UnstableBlock {
                state, trace, det, ..
            } => write!(
                f,
                "2x2 block at states {state}..{}: trace {trace}, det {det} put a pole on or \
                 outside the unit circle (need |det| < 1 and |trace| < 1 + det)",
                state + 1
            ),
            Self::UnstableSection { section, a1, a2 } => write!(
                f,
                "section {section}: a1 = {a1}, a2 = {a2} put a pole on or outside the unit \
                 circle (need |a2| < 1 and |a1| < 1 + a2)"
            ),
        }
    }
}

impl core::error::Error for FilterError {}

/// Why a controller or closed loop could not be built. `what` names the argument as the
/// Python bindings spell it (`"h_sos"`, `"mix_b"`, `"plant_a"`, ...).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ConfigError {
    /// A length or size does not match what the other sizes call for.
    Size {
        /// The argument.
        what: &'static str,
        /// What the other sizes call for.
        expected: usize,
        /// What was given.
        got: usize,
    },
    /// A size that must be at least 1 is 0.
    Empty {
        /// The size, e.g. `"n_ref"`.
        what: &'static str,
    },
    /// A coefficient is NaN or infinite.
    NonFinite {
        /// The argument.
        what: &'static str,
        /// Flat (row-major) index of the value.
        index: usize,
    },
    /// A second-order section of a cascade has `a0 != 1`.
    NotNormalized {
        /// The cascade.
        what: &'static str,
        /// The section.
        section: usize,
    },
    /// A second-order section has a pole on or outside the unit circle.
    UnstableSection {
        /// The cascade.
        what: &'static str,
        /// The section.
        section: usize,
        /// Its `a1`.
        a1: f64,
        /// Its `a2`.
        a2: f64,
    },
    /// A state matrix is not 1x1 and 2x2 diagonal blocks coupled at most one way between
    /// consecutive blocks ([`FilterError::NotBlockDiagonal`]).
    NotBlockDiagonal {
        /// The matrix.
        what: &'static str,
        /// Row of the entry outside the blocks.
        row: usize,
        /// Its column.
        col: usize,
    },
    /// A diagonal block of a state matrix has an eigenvalue on or outside the unit circle.
    UnstableBlock {
        /// The matrix.
        what: &'static str,
        /// First state of the block.
        state: usize,
        /// 1 or 2.
        size: usize,
        /// Trace (the value for a 1x1 block).
        trace: f64,
        /// Determinant (0 for a 1x1 block).
        det: f64,
    },
    /// `mu_bar` outside the open interval (0, 2) of eq. (45).
    MuBar {
        /// The value given.
        got: f64,
    },
    /// `eps` of eq. (45) not a finite positive number.
    Eps {
        /// The value given.
        got: f64,
    },
    /// A guard parameter (docs/guard-rails.md) is out of its range.
    Guard {
        /// The parameter, e.g. `"u_max"`.
        what: &'static str,
        /// The value given.
        got: f64,
        /// What it must be.
        need: &'static str,
    },
    /// A guard parameter name that does not exist, or a value of the wrong kind for it.
    UnknownGuard,
    /// A coefficient of a feedforward basis is out of its range (a pole on or outside the
    /// unit circle, ...).
    OutOfRange {
        /// The argument, e.g. `"laguerre_pole"`.
        what: &'static str,
        /// Flat (row-major) index of the value.
        index: usize,
        /// The value given (the pole's radius for a complex pole).
        got: f64,
        /// What it must be.
        need: &'static str,
    },
    /// A feedforward basis or update algorithm name this build does not know.
    UnknownName {
        /// `"basis"` or `"update"`.
        what: &'static str,
        /// The names it knows.
        known: &'static [&'static str],
    },
    /// A checkpoint of another controller's sizes.
    CheckpointSizes {
        /// Its actuators.
        n_act: usize,
        /// Its regressor length.
        n_regressor: usize,
        /// This controller's actuators.
        want_n_act: usize,
        /// This controller's regressor length.
        want_n_regressor: usize,
    },
    /// A checkpoint of another controller (its identity differs).
    CheckpointIdentity {
        /// The identity it records.
        got: u32,
        /// This controller's identity.
        want: u32,
    },
    /// A size a caller asked for exceeds its bound in [`crate::container::Limits`].
    TooLarge {
        /// The argument, e.g. `"n_samples"`.
        what: &'static str,
        /// The value given.
        got: u64,
        /// The bound it exceeds.
        limit: Limit,
        /// The bound's value.
        max: u64,
    },
    /// A sample of a signal that must be finite is NaN or infinite: the true floor motion
    /// of a simulation, which drives the plant (a measurement fault is injected through the
    /// sensor noises or overrides instead, where the guard sees it).
    NonFiniteSample {
        /// The signal, e.g. `"a0"`.
        what: &'static str,
        /// Its channel.
        channel: usize,
        /// Its sample.
        sample: usize,
    },
    /// Weights to load are beyond a bound on `||w||_2`.
    WeightNorm {
        /// The argument or entry, e.g. `"w"`.
        what: &'static str,
        /// Their norm.
        norm: f64,
        /// The bound.
        max: f64,
        /// Which bound: the guard's `w_norm_max` or `Limits::max_w_norm`.
        bound: &'static str,
    },
    /// The algebraic loop `I + d_fb D_u fb_gain` of the closed loop is singular.
    SingularLoop {
        /// Elimination step at which no usable pivot was left.
        step: usize,
        /// Largest remaining pivot magnitude.
        pivot: f64,
    },
    /// A form of a kernel asked for a controller it does not run.
    NotInForm {
        /// The form.
        form: &'static str,
        /// What it runs.
        runs: &'static str,
        /// The form that runs any controller.
        instead: &'static str,
    },
}

impl ConfigError {
    /// Name a [`FilterError`] of a cascade `what`.
    pub(crate) fn cascade(what: &'static str) -> impl Fn(FilterError) -> Self {
        move |e| Self::from_filter(e, [what; 4])
    }

    /// Name a [`FilterError`] of a state-space system whose `[a, b, c, d]` are `names`.
    pub(crate) fn matrices(names: [&'static str; 4]) -> impl Fn(FilterError) -> Self {
        move |e| Self::from_filter(e, names)
    }

    fn from_filter(e: FilterError, names: [&'static str; 4]) -> Self {
        let name = |what: &str| match what {
            "b" => names[1],
            "c" => names[2],
            "d" => names[3],
            _ => names[0],
        };
        match e {
            FilterError::DimensionMismatch {
                what,
                expected,
                got,
            } => Self::Size {
                what: name(what),
                expected,
                got,
            },
            FilterError::NonFinite { what, index } => Self::NonFinite {
                what: name(what),
                index,
            },
            FilterError::NotNormalized { section } => Self::NotNormalized {
                what: names[0],
                section,
            },
            FilterError::NotBlockDiagonal { row, col } => Self::NotBlockDiagonal {
                what: names[0],
                row,
                col,
            },
            FilterError::UnstableBlock {
                state,
                size,
                trace,
                det,
            } => Self::UnstableBlock {
                what: names[0],
                state,
                size,
                trace,
                det,
            },
            FilterError::UnstableSection { section, a1, a2 } => Self::UnstableSection {
                what: names[0],
                section,
                a1,
                a2,
            },
        }
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Size {
                what,
                expected,
                got,
            } => write!(f, "{what}: expected {expected} values, got {got}"),
            Self::Empty { what } => write!(f, "{what} must be at least 1, got 0"),
            Self::NonFinite { what, index } => {
                write!(f, "{what}[{index}] (row-major) is not finite")
            }
            Self::NotNormalized { what, section } => write!(
                f,
                "{what}: section {section} must have a0 = 1 (divide the row by a0)"
            ),
            Self::UnstableSection {
                what,
                section,
                a1,
                a2,
            } => write!(
                f,
                "{what}: section {section} has a1 = {a1}, a2 = {a2}, a pole on or outside the \
                 unit circle (need |a2| < 1 and |a1| < 1 + a2)"
            ),
            Self::NotBlockDiagonal { what, row, col } if row.abs_diff(col) == 1 => write!(
                f,
                "{what}[{row}, {col}] and {what}[{col}, {row}] couple a 2x2 block both ways to \
                 the next state, a coupled group of 3 or more (consecutive blocks may be \
                 coupled one way only, by {what}[i+1, i] or {what}[i, i+1] alone, e.g. a \
                 Jordan chain)"
            ),
            Self::NotBlockDiagonal { what, row, col } => write!(
                f,
                "{what}[{row}, {col}] is nonzero off the tridiagonal ({what} must be 1x1/2x2 \
                 diagonal blocks, consecutive ones coupled at most one way, e.g. a real modal \
                 form)"
            ),
            Self::UnstableBlock {
                what,
                state,
                size: 1,
                trace,
                ..
            } => write!(
                f,
                "{what}[{state}, {state}] = {trace}: pole on or outside the unit circle \
                 (need |a| < 1)"
            ),
            Self::UnstableBlock {
                what,
                state,
                trace,
                det,
                ..
            } => write!(
                f,
                "{what}: 2x2 block at states {state}..{} has trace {trace}, det {det}, a pole on \
                 or outside the unit circle (need |det| < 1 and |trace| < 1 + det)",
                state + 1
            ),
            Self::MuBar { got } => {
                write!(f, "mu_bar must lie in the open interval (0, 2), got {got}")
            }
            Self::Eps { got } => write!(f, "eps must be finite and > 0, got {got}"),
            Self::Guard { what, got, need } => {
                write!(f, "guard parameter {what} must be {need}, got {got}")
            }
            Self::UnknownGuard => write!(
                f,
                "unknown guard parameter (see docs/guard-rails.md for the names)"
            ),
            Self::OutOfRange {
                what,
                index,
                got,
                need,
            } => write!(
                f,
                "{what}[{index}] (row-major): {got} is out of range; it must be {need}"
            ),
            Self::NotInForm {
                form,
                runs,
                instead,
            } => write!(
                f,
                "the {form} form runs {runs} only; form {instead:?} runs any controller"
            ),
            Self::UnknownName { what, known } => {
                write!(f, "unknown {what}; this build knows")?;
                for (i, k) in known.iter().enumerate() {
                    write!(f, "{} {k:?}", if i == 0 { "" } else { "," })?;
                }
                Ok(())
            }
            Self::CheckpointSizes {
                n_act,
                n_regressor,
                want_n_act,
                want_n_regressor,
            } => write!(
                f,
                "checkpoint is for n_act = {n_act}, n_regressor = {n_regressor}; this controller \
                 has {want_n_act}, {want_n_regressor}"
            ),
            Self::CheckpointIdentity { got, want } => write!(
                f,
                "checkpoint belongs to controller file {got:#010x}, this is {want:#010x} \
                 (load it into the controller it was saved from)"
            ),
            Self::TooLarge {
                what,
                got,
                limit,
                max,
            } => write!(
                f,
                "{what} is {got}, more than the limit of {max} (Limits::{}); {}",
                limit.field(),
                match limit {
                    Limit::Samples | Limit::Values => {
                        "run it in chunks (each call continues from the state)"
                    }
                    Limit::Lanes => "run the other plants in another Lanes",
                    Limit::Stream => "streams of one seed are 0 to the limit; take another seed",
                    _ => "a larger one needs a larger limit",
                }
            ),
            Self::NonFiniteSample {
                what,
                channel,
                sample,
            } => write!(
                f,
                "{what}[{channel}, {sample}] is not finite: the true floor motion drives the \
                 plant; a faulty measurement goes in n0 (NaN) or a0_override"
            ),
            Self::WeightNorm {
                what,
                norm,
                max,
                bound,
            } => write!(
                f,
                "{what} has ||w||_2 = {norm:e}, more than {bound} = {max:e}: weights beyond it \
                 are a divergence, not a tuned controller"
            ),
            Self::SingularLoop { step, pivot } => write!(
                f,
                "the algebraic loop I + d_fb D_u fb_gain is singular (pivot {pivot} at step \
                 {step}); the loop must be invertible (e.g. d_fb = 0 or D_u = 0)"
            ),
        }
    }
}

impl core::error::Error for ConfigError {}

/// Why a controller spec given argument by argument ([`crate::selftuning::spec::SpecBuilder`])
/// was refused: a name or kind that does not fit the table of entries
/// ([`crate::ControllerSpec::fields`]), or entries that do not make a valid spec (the same
/// [`FormatError`] a controller file with those entries gets).
#[derive(Debug, Clone, PartialEq)]
pub enum SpecError {
    /// No entry of any basis or update algorithm has this name.
    UnknownName {
        /// The name given.
        name: alloc::string::String,
    },
    /// The entry is of another kind (a count given as an array, ...).
    WrongKind {
        /// The entry.
        name: &'static str,
        /// Its kind.
        kind: SpecKind,
        /// The kind it was given as.
        given: SpecKind,
    },
    /// The entry belongs to a basis or update algorithm that was not chosen.
    NotAnArgument {
        /// The entry.
        name: &'static str,
        /// The basis chosen (or the default).
        basis: &'static str,
        /// The update algorithm chosen (or the default).
        update: &'static str,
    },
    /// An array's values do not fill its shape, or it has more axes than a file holds.
    Shape {
        /// The entry.
        name: &'static str,
        /// Its axes.
        ndim: usize,
        /// Values the shape calls for (saturating).
        expected: u64,
        /// Values given.
        got: usize,
    },
    /// The entries do not make a valid spec.
    Invalid(FormatError),
}

impl From<FormatError> for SpecError {
    fn from(e: FormatError) -> Self {
        Self::Invalid(e)
    }
}

/// A kind as a message names it.
fn kind_name(kind: SpecKind) -> &'static str {
    match kind {
        SpecKind::Count => "a count (a whole number)",
        SpecKind::Scalar => "a scalar (a real number)",
        SpecKind::Array => "an array",
        SpecKind::ArrayList => "a list of arrays",
        SpecKind::Text => "text",
    }
}

impl fmt::Display for SpecError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::UnknownName { name } => {
                write!(f, "unknown argument {name:?}; the controller takes ")?;
                let mut seen = alloc::vec::Vec::new();
                for field in crate::ControllerSpec::fields() {
                    if !seen.contains(&field.name) {
                        write!(
                            f,
                            "{}{}",
                            if seen.is_empty() { "" } else { ", " },
                            field.name
                        )?;
                        seen.push(field.name);
                    }
                }
                write!(f, ", w0, guard, fs")
            }
            Self::WrongKind { name, kind, given } => write!(
                f,
                "{name} is {}, not {}",
                kind_name(*kind),
                kind_name(*given)
            ),
            Self::NotAnArgument {
                name,
                basis,
                update,
            } => write!(
                f,
                "{name} is not an argument of basis={basis:?} with update={update:?}"
            ),
            Self::Shape {
                name,
                ndim,
                expected,
                got,
            } if *ndim <= crate::container::MAX_NDIM => write!(
                f,
                "{name}: its shape calls for {expected} values, got {got}"
            ),
            Self::Shape { name, ndim, .. } => write!(
                f,
                "{name} has {ndim} axes; a controller file holds arrays of at most {}",
                crate::container::MAX_NDIM
            ),
            Self::Invalid(e) => write!(f, "{e}"),
        }
    }
}

impl core::error::Error for SpecError {}
