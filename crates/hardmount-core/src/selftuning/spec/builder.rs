//! [`SpecBuilder`]: a controller spec given entry by entry, as the bindings take it (Python
//! keywords, the C `hm_spec_*` functions), strict about names and kinds, and read through
//! the same container route as a controller file.

use alloc::{format, string::String, vec::Vec};

use super::{ControllerSpec, SpecField, SpecKind, FIELDS};
use crate::container::{Container, Writer, KIND_CONTROLLER, MAX_NDIM};
use crate::error::SpecError;
use crate::selftuning::{basis::BasisSpec, update::UpdateSpec};

/// One given entry.
#[derive(Debug, Clone, PartialEq)]
enum Value {
    Count(u64),
    Scalar(f64),
    Array(Vec<u64>, Vec<f64>),
    List(Vec<(Vec<u64>, Vec<f64>)>),
    Text(String),
}

/// A controller spec given entry by entry. Each setter refuses a name that is in no table
/// ([`SpecError::UnknownName`]) and a value of another kind than the entry's
/// ([`SpecError::WrongKind`]), leaving the builder as it was; setting an entry again
/// replaces it. [`Self::build`] refuses the entries of a basis or update algorithm that was
/// not chosen ([`SpecError::NotAnArgument`]), writes the entries to a controller file in
/// memory and reads it back with [`ControllerSpec::read`], so that a built spec is
/// validated by the code that validates a file's.
///
/// Allocates while it is built; nothing of it runs per sample.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SpecBuilder {
    entries: Vec<(&'static SpecField, Value)>,
}

/// An array's values must fill its shape, of at most [`MAX_NDIM`] axes.
fn check_shape(field: &'static SpecField, dims: &[u64], data: &[f64]) -> Result<(), SpecError> {
    let expected = dims.iter().fold(1u64, |n, &d| n.saturating_mul(d));
    if dims.len() > MAX_NDIM || expected != data.len() as u64 {
        return Err(SpecError::Shape {
            name: field.name,
            ndim: dims.len(),
            expected,
            got: data.len(),
        });
    }
    Ok(())
}

impl ControllerSpec {
    /// The entry `name` of any basis or update algorithm, or [`SpecError::UnknownName`].
    pub fn field(name: &str) -> Result<&'static SpecField, SpecError> {
        Self::fields()
            .find(|f| f.name == name)
            .ok_or_else(|| SpecError::UnknownName { name: name.into() })
    }
}

impl SpecBuilder {
    /// No entries yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// The entry `name`, which must be of `kind`.
    fn field(name: &str, kind: SpecKind) -> Result<&'static SpecField, SpecError> {
        let field = ControllerSpec::field(name)?;
        if field.kind != kind {
            return Err(SpecError::WrongKind {
                name: field.name,
                kind: field.kind,
                given: kind,
            });
        }
        Ok(field)
    }

    fn put(&mut self, field: &'static SpecField, value: Value) -> &mut Self {
        match self.entries.iter_mut().find(|(f, _)| f.name == field.name) {
            Some(e) => e.1 = value,
            None => self.entries.push((field, value)),
        }
        self
    }

    /// A count entry (`n_ref`, `fir_taps`, ...); its range is checked by [`Self::build`].
    pub fn set_count(&mut self, name: &str, value: u64) -> Result<&mut Self, SpecError> {
        let f = Self::field(name, SpecKind::Count)?;
        Ok(self.put(f, Value::Count(value)))
    }

    /// A scalar entry (`mu_bar`, `beta`, ...).
    pub fn set_scalar(&mut self, name: &str, value: f64) -> Result<&mut Self, SpecError> {
        let f = Self::field(name, SpecKind::Scalar)?;
        Ok(self.put(f, Value::Scalar(value)))
    }

    /// An array entry of shape `dims` (row-major `data`, whose length must be the product
    /// of `dims`; at most [`MAX_NDIM`] axes). The shape the entry needs is checked by
    /// [`Self::build`].
    pub fn set_array(
        &mut self,
        name: &str,
        dims: &[u64],
        data: &[f64],
    ) -> Result<&mut Self, SpecError> {
        let f = Self::field(name, SpecKind::Array)?;
        check_shape(f, dims, data)?;
        Ok(self.put(f, Value::Array(dims.to_vec(), data.to_vec())))
    }

    /// Declare the list entry `name` (`deriv_sos`, ...) given, with no items yet, dropping
    /// any pushed before (an empty list is given, and so refused if of another algorithm).
    pub fn start_array_list(&mut self, name: &str) -> Result<&mut Self, SpecError> {
        let f = Self::field(name, SpecKind::ArrayList)?;
        Ok(self.put(f, Value::List(Vec::new())))
    }

    /// Append one array to the list entry `name` (stored as `<name>.0`, `<name>.1`, ...),
    /// shapes as [`Self::set_array`].
    pub fn push_array_item(
        &mut self,
        name: &str,
        dims: &[u64],
        data: &[f64],
    ) -> Result<&mut Self, SpecError> {
        let f = Self::field(name, SpecKind::ArrayList)?;
        check_shape(f, dims, data)?;
        let item = (dims.to_vec(), data.to_vec());
        match self.entries.iter_mut().find(|(g, _)| g.name == f.name) {
            Some((_, Value::List(items))) => items.push(item),
            _ => {
                self.put(f, Value::List(alloc::vec![item]));
            }
        }
        Ok(self)
    }

    /// A text entry (`basis`, `update`).
    pub fn set_text(&mut self, name: &str, value: &str) -> Result<&mut Self, SpecError> {
        let f = Self::field(name, SpecKind::Text)?;
        Ok(self.put(f, Value::Text(value.into())))
    }

    /// The text given for `name`, if any.
    fn text(&self, name: &str) -> Option<&str> {
        self.entries.iter().find_map(|(f, v)| match v {
            Value::Text(t) if f.name == name => Some(t.as_str()),
            _ => None,
        })
    }

    /// Each entry must belong to the controller, the chosen basis or the chosen update.
    fn refuse_other_algorithms(&self) -> Result<(), SpecError> {
        let pick = |names: &[&str], chosen: Option<&str>| {
            let name = chosen.unwrap_or(names[0]);
            names.iter().position(|n| *n == name)
        };
        let (Some(b), Some(u)) = (
            pick(BasisSpec::NAMES, self.text("basis")),
            pick(UpdateSpec::NAMES, self.text("update")),
        ) else {
            return Ok(()); // an unknown name: the reader says which names exist
        };
        let own = |fields: &[SpecField], name| fields.iter().any(|f| f.name == name);
        for (f, _) in &self.entries {
            if !(own(FIELDS, f.name)
                || own(BasisSpec::FIELDS[b], f.name)
                || own(UpdateSpec::FIELDS[u], f.name))
            {
                return Err(SpecError::NotAnArgument {
                    name: f.name,
                    basis: BasisSpec::NAMES[b],
                    update: UpdateSpec::NAMES[u],
                });
            }
        }
        Ok(())
    }

    /// The entries as a controller file (without weights, guard or sample rate).
    fn to_bytes(&self) -> Vec<u8> {
        let mut w = Writer::new(KIND_CONTROLLER);
        for (f, v) in &self.entries {
            match v {
                // Beyond i64: the reader refuses it as out of range.
                Value::Count(n) => w.i64(f.name, i64::try_from(*n).unwrap_or(i64::MAX)),
                Value::Scalar(x) => w.f64(f.name, &[], &[*x]),
                Value::Array(dims, data) => w.f64(f.name, dims, data),
                Value::List(items) => {
                    for (i, (dims, data)) in items.iter().enumerate() {
                        w.f64(&format!("{}.{i}", f.name), dims, data);
                    }
                    &mut w
                }
                Value::Text(t) => w.text(f.name, t),
            };
        }
        w.finish()
    }

    /// The spec: refuses the arguments of an algorithm not chosen, then reads the entries as
    /// a controller file's ([`Container::parse_kind`], [`ControllerSpec::read`]).
    pub fn build(&self) -> Result<ControllerSpec, SpecError> {
        self.refuse_other_algorithms()?;
        let bytes = self.to_bytes();
        let c = Container::parse_kind(&bytes, KIND_CONTROLLER)?;
        Ok(ControllerSpec::read(&c)?)
    }
}

#[cfg(test)]
mod tests;
