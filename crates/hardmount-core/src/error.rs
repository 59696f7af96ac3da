use core::fmt;

/// Why a filter could not be built. Returned by constructors only, never by `process`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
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
        }
    }
}

impl core::error::Error for FilterError {}
