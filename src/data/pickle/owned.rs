//! Turns the machine's shared values into an owned [`PyValue`] tree.

use super::budget::Budget;
use super::callables::Obj;
use super::machine::Val;
use super::value::PyValue;
use super::FormatError;

/// Deepest nesting turned into a [`PyValue`]; deeper (or self-referencing) data is refused.
const MAX_DEPTH: usize = 100;

/// Copies the shared machine value into an owned tree, refusing cycles, absurd nesting, and
/// shared references repeated so often that the copy would dwarf the file ("billion laughs").
pub(super) struct Copier<'b> {
    budget: &'b mut Budget,
}

impl<'b> Copier<'b> {
    pub(super) fn new(budget: &'b mut Budget) -> Copier<'b> {
        Copier { budget }
    }

    pub(super) fn copy(&mut self, v: &Val, depth: usize) -> Result<PyValue, FormatError> {
        if depth > MAX_DEPTH {
            return Err(FormatError::TooDeep { max: MAX_DEPTH });
        }
        self.budget.value(owned_bytes(v))?;
        Ok(match v {
            Val::None => PyValue::None,
            Val::Bool(b) => PyValue::Bool(*b),
            Val::Int(i) => PyValue::Int(*i),
            Val::BigInt(width) => {
                PyValue::Opaque(format!("int wider than 64 bits ({width} digits or bytes)"))
            }
            Val::Float(f) => PyValue::Float(*f),
            Val::Str(s) => PyValue::Str(s.to_string()),
            Val::Bytes(b) => PyValue::Bytes(b.to_vec()),
            Val::Tuple(t) => PyValue::Tuple(self.all(t, depth)?),
            Val::List(l) => PyValue::List(self.all(&l.borrow(), depth)?),
            Val::Set(s) => PyValue::Set(self.all(&s.borrow(), depth)?),
            Val::Dict(d) => PyValue::Dict(
                d.borrow()
                    .iter()
                    .map(|(k, v)| Ok((self.copy(k, depth + 1)?, self.copy(v, depth + 1)?)))
                    .collect::<Result<_, FormatError>>()?,
            ),
            Val::Global(g) => PyValue::Global { module: g.0.clone(), name: g.1.clone() },
            Val::Obj(o) => match &*o.borrow() {
                Obj::Dtype(d) => PyValue::Dtype(d.clone()),
                Obj::PendingArray => PyValue::Opaque("numpy array without its state".into()),
                Obj::Array(a) => PyValue::Array(a.clone()),
                Obj::Opaque(what) => PyValue::Opaque(what.clone()),
            },
        })
    }

    fn all(&mut self, items: &[Val], depth: usize) -> Result<Vec<PyValue>, FormatError> {
        items.iter().map(|i| self.copy(i, depth + 1)).collect()
    }
}

/// The bytes a value's owned copy holds beside its own slot (text, data, shape).
fn owned_bytes(v: &Val) -> usize {
    match v {
        Val::Str(s) => s.len(),
        Val::Bytes(b) => b.len(),
        Val::Global(g) => g.0.len() + g.1.len(),
        Val::Obj(o) => match &*o.borrow() {
            Obj::Array(a) => a.data_len() + a.shape.len() * std::mem::size_of::<usize>(),
            Obj::Opaque(what) => what.len(),
            _ => 0,
        },
        _ => 0,
    }
}
