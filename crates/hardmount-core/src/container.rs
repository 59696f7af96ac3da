//! The versioned binary container of controller files and weight checkpoints
//! (docs/export-format.md): a little-endian header, named typed arrays, a CRC-32 trailer.
//!
//! [`Container::parse`] checks every length before it reads and never panics: a short,
//! corrupt, truncated or foreign file is an `Err` that says what is wrong. Every size a
//! file declares is checked against [`Limits`] before anything of that size is allocated,
//! and allocations of declared sizes are fallible, so a hostile file is an error, never an
//! abort.

use alloc::vec::Vec;
use core::fmt;

use crate::ConfigError;

/// First eight bytes of every file.
pub const MAGIC: [u8; 8] = *b"HRDMOUNT";
/// The format version this build reads and writes.
pub const VERSION: u32 = 1;
/// `kind` of a controller file.
pub const KIND_CONTROLLER: u32 = 1;
/// `kind` of a weight checkpoint.
pub const KIND_WEIGHTS: u32 = 2;
/// Bytes of the header: magic, version, kind, total length, entry count, reserved.
pub const HEADER_LEN: usize = 32;
/// Bytes of the trailer (CRC-32).
pub const TRAILER_LEN: usize = 4;
/// Most entries a file may have by default ([`Limits::max_entries`]).
pub const MAX_ENTRIES: u32 = 1024;
/// Most dimensions of an array.
pub const MAX_NDIM: usize = 4;

/// Element type of an entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    /// IEEE 754 binary64, little-endian (code 1).
    F64,
    /// Two's-complement 64-bit integer, little-endian (code 2).
    I64,
    /// UTF-8 text, one-dimensional, shape = byte count (code 3).
    Text,
}

impl Dtype {
    fn from_code(c: u8) -> Option<Self> {
        match c {
            1 => Some(Self::F64),
            2 => Some(Self::I64),
            3 => Some(Self::Text),
            _ => None,
        }
    }

    fn code(self) -> u8 {
        match self {
            Self::F64 => 1,
            Self::I64 => 2,
            Self::Text => 3,
        }
    }

    fn size(self) -> usize {
        match self {
            Self::F64 | Self::I64 => 8,
            Self::Text => 1,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Self::F64 => "f64",
            Self::I64 => "i64",
            Self::Text => "text",
        }
    }
}

/// A shape of up to [`MAX_NDIM`] dimensions; in an expected shape [`Shape::ANY`] matches
/// every extent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shape {
    ndim: u8,
    dims: [u64; MAX_NDIM],
}

impl Shape {
    /// Wildcard extent in an expected shape.
    pub const ANY: u64 = u64::MAX;

    /// From `dims` (at most [`MAX_NDIM`]; extra ones are dropped).
    pub fn new(dims: &[u64]) -> Self {
        let mut d = [0; MAX_NDIM];
        let ndim = dims.len().min(MAX_NDIM);
        d[..ndim].copy_from_slice(&dims[..ndim]);
        Self {
            ndim: ndim as u8,
            dims: d,
        }
    }

    /// The extents.
    pub fn dims(&self) -> &[u64] {
        &self.dims[..usize::from(self.ndim)]
    }

    fn matches(&self, want: &Shape) -> bool {
        self.ndim == want.ndim
            && self
                .dims()
                .iter()
                .zip(want.dims())
                .all(|(&g, &w)| w == Self::ANY || g == w)
    }
}

impl fmt::Display for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("(")?;
        for (i, &d) in self.dims().iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            if d == Self::ANY {
                f.write_str("any")?;
            } else {
                write!(f, "{d}")?;
            }
        }
        f.write_str(if self.ndim == 1 { ",)" } else { ")" })
    }
}

/// The bounds of [`Limits`], to name one in an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Limit {
    /// [`Limits::max_file_bytes`].
    FileBytes,
    /// [`Limits::max_entries`].
    Entries,
    /// [`Limits::max_name_len`].
    NameLen,
    /// [`Limits::max_elements`].
    Elements,
    /// [`Limits::max_channels`].
    Channels,
    /// [`Limits::max_sections`].
    Sections,
    /// [`Limits::max_states`].
    States,
    /// [`Limits::max_state_values`].
    StateValues,
    /// [`Limits::max_lanes`].
    Lanes,
    /// [`Limits::max_samples`].
    Samples,
    /// [`Limits::max_values`].
    Values,
    /// [`Limits::max_stream`].
    Stream,
}

impl Limit {
    /// The field of [`Limits`] that holds it.
    pub fn field(self) -> &'static str {
        match self {
            Self::FileBytes => "max_file_bytes",
            Self::Entries => "max_entries",
            Self::NameLen => "max_name_len",
            Self::Elements => "max_elements",
            Self::Channels => "max_channels",
            Self::Sections => "max_sections",
            Self::States => "max_states",
            Self::StateValues => "max_state_values",
            Self::Lanes => "max_lanes",
            Self::Samples => "max_samples",
            Self::Values => "max_values",
            Self::Stream => "max_stream",
        }
    }

    fn unit(self) -> &'static str {
        match self {
            Self::FileBytes | Self::NameLen => "bytes",
            Self::Entries => "entries",
            Self::Elements => "elements",
            Self::Channels => "channels",
            Self::Sections => "sections",
            Self::States => "states",
            Self::StateValues | Self::Values => "values",
            Self::Lanes => "lanes",
            Self::Samples => "samples",
            Self::Stream => "streams",
        }
    }
}

/// Sizes a file may declare and a caller may ask for (docs/export-format.md, "Limits").
/// The parser checks each declared size against its bound before it allocates anything of
/// that size; the loaders of controller files and checkpoints check the channel, section
/// and state counts before they build filters, and the weights before they are used. The
/// simulation entry points ([`crate::selftuning::lanes`], [`crate::excitation`]) check the
/// lanes, samples and streams a caller asks for the same way, before they allocate or run.
/// The defaults fit a real isolator with room to spare (the paper's controller has 6
/// channels of each kind and is about 10.6 kB).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Largest file, in bytes (readers refuse a larger file before reading it).
    pub max_file_bytes: u64,
    /// Most entries of one file.
    pub max_entries: u32,
    /// Longest entry name, in bytes.
    pub max_name_len: usize,
    /// Most elements of all arrays of one file together (bytes for text).
    pub max_elements: u64,
    /// Most channels of one kind: `n_ref`, `n_sens`, `n_act`.
    pub max_channels: u64,
    /// Most second-order sections of one cascade (`h_sos`, `n_sos`, ...).
    pub max_sections: u64,
    /// Most states of one state-space block (`mix_a` is `m x m`).
    pub max_states: u64,
    /// Most `f64` values of coefficients and state a controller may need, as its loader
    /// computes it from the declared sizes (see [`Limits::product`]).
    pub max_state_values: u64,
    /// Largest `||w||_2` of weights a controller is loaded with (a file's `w`, a
    /// checkpoint, `w0`), on top of the guard's `w_norm_max`: that is off by default, and
    /// finite weights of 1e300 would drive the output to 1e305 without a fault.
    pub max_w_norm: f64,
    /// Most lanes of one [`crate::selftuning::lanes::LanesConfig`] (about 20 kB of state
    /// each for the paper's controller).
    pub max_lanes: u64,
    /// Most samples of one call that allocates its output (a lanes run, an excitation
    /// block), and the largest decimation; longer runs go in chunks, which continue.
    pub max_samples: u64,
    /// Most `f64` values such a call returns, all outputs together (`K x N` costs plus the
    /// weight snapshots of a lanes run).
    pub max_values: u64,
    /// Largest stream index of an excitation: stream `s` of a seed is `s` jumps of 2^128
    /// steps, about 0.3 us each, so this bounds the time a constructor may take.
    pub max_stream: u64,
}

impl Limits {
    /// The defaults: 16 MiB, 1024 entries, names of 128 bytes, 2 Mi elements (16 MiB of
    /// `f64`), 64 channels, 512 sections, 1024 states, 4 Mi state values (32 MiB); weights
    /// of norm 1e12 (the paper's `w*` has norm 1.2e3 in SI units, so this leaves nine
    /// decades for other units, and `1e12 x a0_max` is still far from overflow); 4096 lanes
    /// (80 MiB of state), 16 Mi samples per call (44 min at 6.4 kHz), 128 Mi values per call
    /// (1 GiB of `f64`), stream 65535 (20 ms of jumps).
    pub const DEFAULT: Self = Self {
        max_file_bytes: 16 << 20,
        max_entries: MAX_ENTRIES,
        max_name_len: 128,
        max_elements: 2 << 20,
        max_channels: 64,
        max_sections: 512,
        max_states: 1024,
        max_state_values: 4 << 20,
        max_w_norm: 1e12,
        max_lanes: 4096,
        max_samples: 16 << 20,
        max_values: 128 << 20,
        max_stream: 65535,
    };

    /// The value of bound `limit`.
    pub fn get(&self, limit: Limit) -> u64 {
        match limit {
            Limit::FileBytes => self.max_file_bytes,
            Limit::Entries => u64::from(self.max_entries),
            Limit::NameLen => self.max_name_len as u64,
            Limit::Elements => self.max_elements,
            Limit::Channels => self.max_channels,
            Limit::Sections => self.max_sections,
            Limit::States => self.max_states,
            Limit::StateValues => self.max_state_values,
            Limit::Lanes => self.max_lanes,
            Limit::Samples => self.max_samples,
            Limit::Values => self.max_values,
            Limit::Stream => self.max_stream,
        }
    }

    /// `declared` if it is within `limit`, else [`FormatError::TooLarge`] naming `what`
    /// (an entry name, or e.g. "the file") and the bound.
    pub fn check(
        &self,
        limit: Limit,
        what: &'static str,
        declared: u64,
    ) -> Result<u64, FormatError> {
        let max = self.get(limit);
        if declared > max {
            return Err(FormatError::TooLarge {
                what,
                declared,
                limit,
                max,
            });
        }
        Ok(declared)
    }

    /// The product of `factors` if it is within [`Limits::max_state_values`] (an overflow
    /// is refused as too large): a loader's bound on what the declared sizes will make it
    /// allocate, checked before it allocates.
    pub fn product(&self, what: &'static str, factors: &[u64]) -> Result<u64, FormatError> {
        let p = factors
            .iter()
            .try_fold(1u64, |p, &f| p.checked_mul(f))
            .unwrap_or(u64::MAX);
        self.check(Limit::StateValues, what, p)
    }
}

/// Bounds on what a caller asks for at run time: the same table, errors of the run
/// ([`ConfigError`]) rather than of a file.
impl Limits {
    /// `got` as a `usize` if it is within `limit`, else [`ConfigError::TooLarge`] naming
    /// the argument `what` and the bound.
    pub fn check_arg(
        &self,
        limit: Limit,
        what: &'static str,
        got: u64,
    ) -> Result<usize, ConfigError> {
        let max = self.get(limit);
        match usize::try_from(got) {
            Ok(n) if got <= max => Ok(n),
            _ => Err(ConfigError::TooLarge {
                what,
                got,
                limit,
                max,
            }),
        }
    }

    /// The sum of the products `terms` (each a list of factors) as a `usize` if it is
    /// within [`Limits::max_values`] (an overflow is refused as too large): what a call
    /// will allocate for its outputs, checked before it allocates.
    pub fn check_values(&self, what: &'static str, terms: &[&[u64]]) -> Result<usize, ConfigError> {
        let total = terms
            .iter()
            .try_fold(0u64, |sum, t| {
                let p = t.iter().try_fold(1u64, |p, &f| p.checked_mul(f))?;
                sum.checked_add(p)
            })
            .unwrap_or(u64::MAX);
        self.check_arg(Limit::Values, what, total)
    }

    /// Weights `w` a controller is to be loaded with: finite, and `||w||_2` within both
    /// `w_norm_max` (the guard's bound on adapted weights, infinity when off) and
    /// [`Limits::max_w_norm`], so that loaded weights pass what adapted ones must.
    pub fn check_weights(
        &self,
        what: &'static str,
        w: &[f64],
        w_norm_max: f64,
    ) -> Result<(), ConfigError> {
        if let Some(index) = crate::first_non_finite(w) {
            return Err(ConfigError::NonFinite { what, index });
        }
        // Scaled by the largest |w_i|, so finite weights near f64::MAX get a finite norm.
        let scale = w.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let norm = if scale > 0.0 {
            scale * libm::sqrt(w.iter().map(|v| (v / scale) * (v / scale)).sum::<f64>())
        } else {
            0.0
        };
        for (max, bound) in [
            (w_norm_max, "the guard's w_norm_max"),
            (self.max_w_norm, "Limits::max_w_norm"),
        ] {
            if norm > max {
                return Err(ConfigError::WeightNorm {
                    what,
                    norm,
                    max,
                    bound,
                });
            }
        }
        Ok(())
    }
}

impl Default for Limits {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// An empty vector with room for `n` values, or [`FormatError::OutOfMemory`].
pub fn try_vec<T>(n: usize, what: &'static str) -> Result<Vec<T>, FormatError> {
    let mut v = Vec::new();
    v.try_reserve_exact(n)
        .map_err(|_| FormatError::OutOfMemory {
            what,
            bytes: (n as u64).saturating_mul(core::mem::size_of::<T>() as u64),
        })?;
    Ok(v)
}

/// Why a file was refused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FormatError {
    /// Shorter than a header and a trailer.
    TooShort {
        /// Bytes given.
        len: usize,
    },
    /// The first eight bytes are not [`MAGIC`].
    BadMagic,
    /// A format version this build does not read.
    UnsupportedVersion {
        /// The file's version.
        got: u32,
    },
    /// A file of another kind (controller vs checkpoint).
    WrongKind {
        /// The kind wanted.
        expected: u32,
        /// The file's kind.
        got: u32,
    },
    /// The header's total length differs from the bytes given (truncated or padded).
    Length {
        /// Length recorded in the header.
        header: u64,
        /// Bytes given.
        actual: usize,
    },
    /// The CRC-32 over the file does not match the trailer.
    Checksum {
        /// Trailer value.
        stored: u32,
        /// CRC-32 of the bytes before the trailer.
        computed: u32,
    },
    /// The entry table is inconsistent (checked after the checksum, so only a file written
    /// wrongly gets here).
    Malformed {
        /// Byte offset where parsing stopped.
        offset: usize,
        /// What was wrong.
        what: &'static str,
    },
    /// A required entry is absent.
    Missing {
        /// Its name.
        name: &'static str,
    },
    /// An entry has another element type.
    WrongType {
        /// Its name.
        name: &'static str,
        /// The type wanted.
        expected: Dtype,
        /// The file's type.
        got: Dtype,
    },
    /// An entry has another shape.
    WrongShape {
        /// Its name.
        name: &'static str,
        /// The shape wanted (`any` where free).
        expected: Shape,
        /// The file's shape.
        got: Shape,
    },
    /// An integer entry is out of its range.
    Value {
        /// Its name.
        name: &'static str,
        /// What it must be.
        need: &'static str,
    },
    /// A declared size exceeds its bound in [`Limits`].
    TooLarge {
        /// What declared it: an entry name, "the file", "the entry table", ...
        what: &'static str,
        /// The size declared.
        declared: u64,
        /// The bound it exceeds.
        limit: Limit,
        /// The bound's value.
        max: u64,
    },
    /// Memory for a declared size could not be allocated.
    OutOfMemory {
        /// What it was for.
        what: &'static str,
        /// Bytes asked for.
        bytes: u64,
    },
    /// The arrays are well formed but do not make a valid controller.
    Config(ConfigError),
}

impl From<ConfigError> for FormatError {
    fn from(e: ConfigError) -> Self {
        Self::Config(e)
    }
}

impl fmt::Display for FormatError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::TooShort { len } => write!(
                f,
                "not a hardmount file: {len} bytes, shorter than the {} of header and checksum",
                HEADER_LEN + TRAILER_LEN
            ),
            Self::BadMagic => write!(
                f,
                "not a hardmount file: it does not start with \"HRDMOUNT\""
            ),
            Self::UnsupportedVersion { got } => write!(
                f,
                "unsupported file format version {got}: this build reads version {VERSION}"
            ),
            Self::WrongKind { expected, got } => write!(
                f,
                "wrong kind of file: expected {} (kind {expected}), got kind {got}",
                kind_name(expected)
            ),
            Self::Length { header, actual } if (actual as u64) < header => write!(
                f,
                "file is truncated: the header says {header} bytes, got {actual}"
            ),
            Self::Length { header, actual } => write!(
                f,
                "file has trailing bytes: the header says {header} bytes, got {actual}"
            ),
            Self::Checksum { stored, computed } => write!(
                f,
                "checksum mismatch (file corrupt): stored CRC-32 {stored:#010x}, computed \
                 {computed:#010x}"
            ),
            Self::Malformed { offset, what } => {
                write!(f, "malformed file at byte {offset}: {what}")
            }
            Self::Missing { name } => write!(f, "entry {name:?} is missing"),
            Self::WrongType {
                name,
                expected,
                got,
            } => write!(
                f,
                "entry {name:?} must be {}, got {}",
                expected.name(),
                got.name()
            ),
            Self::WrongShape {
                name,
                expected,
                got,
            } => write!(f, "entry {name:?} must have shape {expected}, got {got}"),
            Self::Value { name, need } => write!(f, "entry {name:?} must be {need}"),
            Self::TooLarge {
                what,
                declared,
                limit,
                max,
            } => write!(
                f,
                "{what} is {declared} {unit}, more than the limit of {max} {unit} \
                 (Limits::{field}); a larger file needs a larger limit",
                unit = limit.unit(),
                field = limit.field()
            ),
            Self::OutOfMemory { what, bytes } => write!(
                f,
                "out of memory: could not allocate {bytes} bytes for {what}"
            ),
            Self::Config(e) => write!(f, "invalid controller: {e}"),
        }
    }
}

impl core::error::Error for FormatError {}

fn kind_name(kind: u32) -> &'static str {
    match kind {
        KIND_CONTROLLER => "a controller file",
        KIND_WEIGHTS => "a weight checkpoint",
        _ => "an unknown kind",
    }
}

/// CRC-32 of `data` (ISO-HDLC, the same as Python's `zlib.crc32`).
pub fn crc32(data: &[u8]) -> u32 {
    crc32fast::hash(data)
}

/// One named array of a parsed file, borrowing its bytes.
#[derive(Debug, Clone, Copy)]
pub struct Entry<'a> {
    name: &'a str,
    dtype: Dtype,
    shape: Shape,
    len: usize,
    data: &'a [u8],
}

impl<'a> Entry<'a> {
    /// Its name.
    pub fn name(&self) -> &'a str {
        self.name
    }

    /// Its element type.
    pub fn dtype(&self) -> Dtype {
        self.dtype
    }

    /// Its shape.
    pub fn shape(&self) -> Shape {
        self.shape
    }

    /// Number of elements (bytes for text).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether it has no elements.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    fn words(&self) -> impl Iterator<Item = [u8; 8]> + 'a {
        self.data.chunks_exact(8).map(|c| {
            let mut w = [0; 8];
            w.copy_from_slice(c);
            w
        })
    }

    /// The values of an `f64` entry, C order (`None` for another type, or if memory for
    /// them cannot be allocated: [`Container::f64_array`] says which).
    pub fn f64_values(&self) -> Option<Vec<f64>> {
        self.values(Dtype::F64, f64::from_le_bytes).ok()?
    }

    /// The values of an `i64` entry, C order (`None` as for [`Self::f64_values`]).
    pub fn i64_values(&self) -> Option<Vec<i64>> {
        self.values(Dtype::I64, i64::from_le_bytes).ok()?
    }

    /// The first element of an 8-byte entry, without allocating.
    fn first_word(&self) -> Option<[u8; 8]> {
        self.words().next()
    }

    /// The values, if the entry is of `dtype`, in memory reserved fallibly.
    fn values<T>(
        &self,
        dtype: Dtype,
        from: fn([u8; 8]) -> T,
    ) -> Result<Option<Vec<T>>, FormatError> {
        if self.dtype != dtype {
            return Ok(None);
        }
        let mut v = try_vec(self.len, "the values of an entry")?;
        v.extend(self.words().map(from));
        Ok(Some(v))
    }

    /// The text of a text entry (`None` for another type or invalid UTF-8).
    pub fn text(&self) -> Option<&'a str> {
        match self.dtype {
            Dtype::Text => core::str::from_utf8(self.data).ok(),
            _ => None,
        }
    }
}

/// A parsed file: its kind and its entries, in file order.
#[derive(Debug, Clone)]
pub struct Container<'a> {
    kind: u32,
    entries: Vec<Entry<'a>>,
    limits: Limits,
}

/// Little-endian reader over a byte slice that refuses to run past the end.
struct Cursor<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], FormatError> {
        let end = self
            .at
            .checked_add(n)
            .filter(|&e| e <= self.bytes.len())
            .ok_or(FormatError::Malformed {
                offset: self.at,
                what,
            })?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }

    fn array<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], FormatError> {
        let mut a = [0; N];
        a.copy_from_slice(self.take(N, what)?);
        Ok(a)
    }
}

fn valid_name(name: &[u8]) -> bool {
    !name.is_empty()
        && name
            .iter()
            .all(|&b| b.is_ascii_alphanumeric() || b == b'_' || b == b'.')
}

impl<'a> Container<'a> {
    /// Parse and verify `bytes` within the default [`Limits`]; see [`Self::parse_with`].
    pub fn parse(bytes: &'a [u8]) -> Result<Self, FormatError> {
        Self::parse_with(bytes, &Limits::DEFAULT)
    }

    /// Parse and verify `bytes`: magic, version, length, checksum, then the entry table
    /// (names `[A-Za-z0-9_.]+`, unique; at most [`MAX_NDIM`] dimensions; every size within
    /// the file). The file's length, entry count, name lengths and element counts are
    /// checked against `limits` before anything is read or allocated for them.
    pub fn parse_with(bytes: &'a [u8], limits: &Limits) -> Result<Self, FormatError> {
        let n = bytes.len();
        if n < HEADER_LEN + TRAILER_LEN {
            return Err(FormatError::TooShort { len: n });
        }
        let mut c = Cursor { bytes, at: 0 };
        if c.array::<8>("magic")? != MAGIC {
            return Err(FormatError::BadMagic);
        }
        let version = u32::from_le_bytes(c.array("version")?);
        if version != VERSION {
            return Err(FormatError::UnsupportedVersion { got: version });
        }
        let kind = u32::from_le_bytes(c.array("kind")?);
        let length = u64::from_le_bytes(c.array("length")?);
        limits.check(Limit::FileBytes, "the file", length)?;
        limits.check(Limit::FileBytes, "the file", n as u64)?;
        if length != n as u64 {
            return Err(FormatError::Length {
                header: length,
                actual: n,
            });
        }
        let body = n - TRAILER_LEN;
        let mut trailer = [0; 4];
        trailer.copy_from_slice(&bytes[body..]);
        let (stored, computed) = (u32::from_le_bytes(trailer), crc32(&bytes[..body]));
        if stored != computed {
            return Err(FormatError::Checksum { stored, computed });
        }
        let count = u32::from_le_bytes(c.array("entry count")?);
        limits.check(Limit::Entries, "the entry table", u64::from(count))?;
        if u32::from_le_bytes(c.array("reserved")?) != 0 {
            return Err(FormatError::Malformed {
                offset: 28,
                what: "reserved header word is not 0",
            });
        }
        let mut c = Cursor {
            bytes: &bytes[..body],
            at: HEADER_LEN,
        };
        let mut entries = try_vec(count as usize, "the entry table")?;
        let mut elements = 0u64;
        for _ in 0..count {
            let start = c.at;
            let name_len = usize::from(u16::from_le_bytes(c.array("entry header")?));
            let [code, ndim] = c.array::<2>("entry header")?;
            let dtype = Dtype::from_code(code).ok_or(FormatError::Malformed {
                offset: start + 2,
                what: "unknown element type",
            })?;
            let ndim = usize::from(ndim);
            if ndim > MAX_NDIM || (dtype == Dtype::Text && ndim != 1) {
                return Err(FormatError::Malformed {
                    offset: start + 3,
                    what: "too many dimensions (text needs exactly 1)",
                });
            }
            limits.check(Limit::NameLen, "an entry name", name_len as u64)?;
            let name = c.take(name_len, "entry name")?;
            if !valid_name(name) {
                return Err(FormatError::Malformed {
                    offset: start + 4,
                    what: "entry name must be 1-65535 of [A-Za-z0-9_.]",
                });
            }
            // Checked to be ASCII just above.
            let name = core::str::from_utf8(name).map_err(|_| FormatError::Malformed {
                offset: start + 4,
                what: "entry name is not ASCII",
            })?;
            let mut dims = [0u64; MAX_NDIM];
            let mut len = 1usize;
            for d in dims.iter_mut().take(ndim) {
                *d = u64::from_le_bytes(c.array("dimensions")?);
                len = usize::try_from(*d)
                    .ok()
                    .and_then(|d| len.checked_mul(d))
                    .ok_or(FormatError::Malformed {
                        offset: c.at - 8,
                        what: "array size overflows",
                    })?;
            }
            // Before the data is looked at: a declared size beyond the limit is refused as
            // such, not as running past the end.
            elements = elements.saturating_add(len as u64);
            limits.check(Limit::Elements, "the arrays together", elements)?;
            let size = len
                .checked_mul(dtype.size())
                .ok_or(FormatError::Malformed {
                    offset: c.at,
                    what: "array size overflows",
                })?;
            let data = c.take(size, "array data runs past the end")?;
            if entries.iter().any(|e: &Entry<'_>| e.name == name) {
                return Err(FormatError::Malformed {
                    offset: start,
                    what: "duplicate entry name",
                });
            }
            entries.push(Entry {
                name,
                dtype,
                shape: Shape::new(&dims[..ndim]),
                len,
                data,
            });
        }
        if c.at != body {
            return Err(FormatError::Malformed {
                offset: c.at,
                what: "bytes left after the last entry",
            });
        }
        Ok(Self {
            kind,
            entries,
            limits: *limits,
        })
    }

    /// [`Self::parse`], refusing a file of another kind.
    pub fn parse_kind(bytes: &'a [u8], kind: u32) -> Result<Self, FormatError> {
        Self::parse_kind_with(bytes, kind, &Limits::DEFAULT)
    }

    /// [`Self::parse_with`], refusing a file of another kind.
    pub fn parse_kind_with(
        bytes: &'a [u8],
        kind: u32,
        limits: &Limits,
    ) -> Result<Self, FormatError> {
        let c = Self::parse_with(bytes, limits)?;
        if c.kind != kind {
            return Err(FormatError::WrongKind {
                expected: kind,
                got: c.kind,
            });
        }
        Ok(c)
    }

    /// The limits it was parsed with, for the loaders' own checks.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// The file's kind ([`KIND_CONTROLLER`], [`KIND_WEIGHTS`], ...).
    pub fn kind(&self) -> u32 {
        self.kind
    }

    /// Every entry, in file order.
    pub fn entries(&self) -> &[Entry<'a>] {
        &self.entries
    }

    /// The entry `name`, if present.
    pub fn get(&self, name: &str) -> Option<&Entry<'a>> {
        self.entries.iter().find(|e| e.name == name)
    }

    /// The `f64` entry `name` with a shape matching `shape` ([`Shape::ANY`] for free
    /// extents); returns its values and its shape.
    pub fn f64_array(
        &self,
        name: &'static str,
        shape: &[u64],
    ) -> Result<(Vec<f64>, Shape), FormatError> {
        let e = self.typed(name, Dtype::F64, shape)?;
        let v = e.values(Dtype::F64, f64::from_le_bytes)?;
        Ok((v.unwrap_or_default(), e.shape))
    }

    /// The `f64` entry `name` of shape `(k, 6)`: `k` second-order sections (scipy `sos`
    /// rows), `k` at most [`Limits::max_sections`].
    pub fn sos(&self, name: &'static str) -> Result<Vec<[f64; 6]>, FormatError> {
        let e = self.typed(name, Dtype::F64, &[Shape::ANY, 6])?;
        let k = self
            .limits
            .check(Limit::Sections, name, e.shape.dims()[0])?;
        let mut v = try_vec(k as usize, "second-order sections")?;
        v.extend(e.data.chunks_exact(48).map(|row| {
            let mut s = [0.0; 6];
            for (x, w) in s.iter_mut().zip(row.chunks_exact(8)) {
                let mut b = [0; 8];
                b.copy_from_slice(w);
                *x = f64::from_le_bytes(b);
            }
            s
        }));
        Ok(v)
    }

    /// The `i64` scalar `name` as a channel count: in `[0, max_channels]`.
    pub fn channels(&self, name: &'static str) -> Result<usize, FormatError> {
        let v = self.count(name, u64::MAX)?;
        Ok(self.limits.check(Limit::Channels, name, v)? as usize)
    }

    /// The `f64` scalar (shape `()`) `name`.
    pub fn f64_scalar(&self, name: &'static str) -> Result<f64, FormatError> {
        let (v, _) = self.f64_array(name, &[])?;
        v.first().copied().ok_or(FormatError::Missing { name })
    }

    /// The `i64` scalar `name`, which must lie in `[0, max]`.
    pub fn count(&self, name: &'static str, max: u64) -> Result<u64, FormatError> {
        let e = self.typed(name, Dtype::I64, &[])?;
        let v = e
            .first_word()
            .map(i64::from_le_bytes)
            .ok_or(FormatError::Missing { name })?;
        u64::try_from(v)
            .ok()
            .filter(|&v| v <= max)
            .ok_or(FormatError::Value {
                name,
                need: "a non-negative integer in range",
            })
    }

    fn typed(
        &self,
        name: &'static str,
        dtype: Dtype,
        shape: &[u64],
    ) -> Result<&Entry<'a>, FormatError> {
        let e = self.get(name).ok_or(FormatError::Missing { name })?;
        if e.dtype != dtype {
            return Err(FormatError::WrongType {
                name,
                expected: dtype,
                got: e.dtype,
            });
        }
        let want = Shape::new(shape);
        if shape.len() > MAX_NDIM || !e.shape.matches(&want) {
            return Err(FormatError::WrongShape {
                name,
                expected: want,
                got: e.shape,
            });
        }
        Ok(e)
    }
}

/// Builds a file entry by entry; [`Writer::finish`] writes the header's length and count
/// and appends the checksum.
#[derive(Debug, Clone)]
pub struct Writer {
    buf: Vec<u8>,
    count: u32,
}

impl Writer {
    /// An empty file of `kind`.
    pub fn new(kind: u32) -> Self {
        let mut buf = Vec::with_capacity(4096);
        buf.extend_from_slice(&MAGIC);
        buf.extend_from_slice(&VERSION.to_le_bytes());
        buf.extend_from_slice(&kind.to_le_bytes());
        buf.extend_from_slice(&[0; 16]);
        Self { buf, count: 0 }
    }

    fn head(&mut self, name: &str, dtype: Dtype, shape: &[u64]) {
        debug_assert!(valid_name(name.as_bytes()) && shape.len() <= MAX_NDIM);
        self.buf
            .extend_from_slice(&(name.len() as u16).to_le_bytes());
        self.buf.push(dtype.code());
        self.buf.push(shape.len() as u8);
        self.buf.extend_from_slice(name.as_bytes());
        for d in shape {
            self.buf.extend_from_slice(&d.to_le_bytes());
        }
        self.count += 1;
    }

    /// An `f64` array of `shape` (C order); `data.len()` must be the product of `shape`.
    pub fn f64(&mut self, name: &str, shape: &[u64], data: &[f64]) -> &mut Self {
        self.head(name, Dtype::F64, shape);
        for v in data {
            self.buf.extend_from_slice(&v.to_le_bytes());
        }
        self
    }

    /// An `i64` scalar.
    pub fn i64(&mut self, name: &str, v: i64) -> &mut Self {
        self.head(name, Dtype::I64, &[]);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A text entry.
    pub fn text(&mut self, name: &str, text: &str) -> &mut Self {
        self.head(name, Dtype::Text, &[text.len() as u64]);
        self.buf.extend_from_slice(text.as_bytes());
        self
    }

    /// The finished file.
    pub fn finish(mut self) -> Vec<u8> {
        let len = (self.buf.len() + TRAILER_LEN) as u64;
        self.buf[16..24].copy_from_slice(&len.to_le_bytes());
        self.buf[24..28].copy_from_slice(&self.count.to_le_bytes());
        let crc = crc32(&self.buf);
        self.buf.extend_from_slice(&crc.to_le_bytes());
        self.buf
    }
}

#[cfg(test)]
mod tests;
