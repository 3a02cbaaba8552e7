//! numpy's dtypes and arrays as far as HO-3D's pickles need them: kind, size and byte order, and
//! raw element bytes read back as floats, integers or text.

use super::value::python_shape;

/// A dtype code that cannot be parsed, array data that does not fill its shape, or an array read
/// back as a type it does not hold.
#[derive(Debug, thiserror::Error)]
pub enum NumpyError {
    #[error("empty dtype code {0:?}")]
    EmptyCode(String),
    #[error("dtype code {0:?} is not a kind and a size")]
    BadCode(String),
    #[error("unknown byte order {0:?}")]
    BadByteOrder(String),
    #[error("array data holds {len} bytes, but shape {shape} of {dtype} needs {needed}")]
    DataSize { len: usize, shape: String, dtype: String, needed: String },
    #[error("dtype {0} is not a float type")]
    NotFloat(String),
    #[error("dtype {0} is not an integer type")]
    NotInteger(String),
    #[error("value {0} does not fit in i64")]
    TooLarge(u64),
}

/// Byte order of a numpy dtype.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ByteOrder {
    Little,
    Big,
    /// `|`: single bytes, strings and objects.
    NotApplicable,
}

impl ByteOrder {
    const NATIVE: ByteOrder =
        if cfg!(target_endian = "big") { ByteOrder::Big } else { ByteOrder::Little };

    pub(super) fn from_code(code: &str) -> Result<ByteOrder, NumpyError> {
        match code {
            "<" => Ok(ByteOrder::Little),
            ">" => Ok(ByteOrder::Big),
            "|" => Ok(ByteOrder::NotApplicable),
            "=" | "" => Ok(ByteOrder::NATIVE),
            _ => Err(NumpyError::BadByteOrder(code.to_string())),
        }
    }
}

/// A numpy dtype as far as this reader needs it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DType {
    /// numpy's kind character: `f` float, `i` signed, `u` unsigned, `b` bool, `U` unicode, `S`
    /// bytes, `O` object, `V` void/structured, ...
    pub kind: char,
    pub itemsize: usize,
    pub byte_order: ByteOrder,
    /// Has fields or a sub-array: not a plain scalar type.
    pub structured: bool,
}

impl DType {
    /// Parses numpy's dtype constructor argument (`'f8'`, `'<i4'`, `'U15'`, `'b1'`, `'O8'`).
    pub(super) fn parse(code: &str) -> Result<DType, NumpyError> {
        let (order, rest) = match code.chars().next() {
            Some(c @ ('<' | '>' | '|' | '=')) => {
                (Some(ByteOrder::from_code(&c.to_string())?), &code[1..])
            }
            _ => (None, code),
        };
        let mut chars = rest.chars();
        let kind = chars.next().ok_or_else(|| NumpyError::EmptyCode(code.to_string()))?;
        let digits = chars.as_str();
        let count: usize = if digits.is_empty() {
            0
        } else {
            digits.parse().map_err(|_| NumpyError::BadCode(code.to_string()))?
        };
        let itemsize = if kind == 'U' { count.saturating_mul(4) } else { count };
        let default_order = if itemsize <= 1 || matches!(kind, 'U' | 'S' | 'O' | 'V') {
            ByteOrder::NotApplicable
        } else {
            ByteOrder::NATIVE
        };
        Ok(DType { kind, itemsize, byte_order: order.unwrap_or(default_order), structured: false })
    }

    /// numpy's `dtype.str` spelling: `<f8`, `|b1`, `<U15`.
    pub fn describe(&self) -> String {
        let order = match self.byte_order {
            ByteOrder::Little => '<',
            ByteOrder::Big => '>',
            ByteOrder::NotApplicable => '|',
        };
        let size = if self.kind == 'U' { self.itemsize / 4 } else { self.itemsize };
        let structured = if self.structured { " (structured)" } else { "" };
        format!("{order}{}{size}{structured}", self.kind)
    }

    pub fn is_float(&self) -> bool {
        self.kind == 'f' && !self.structured && matches!(self.itemsize, 2 | 4 | 8)
    }
}

/// A numpy array: raw element bytes in memory order (C or Fortran), with shape and dtype.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    pub shape: Vec<usize>,
    pub dtype: DType,
    pub fortran_order: bool,
    data: Vec<u8>,
}

impl NdArray {
    /// Checks that the data fills the shape exactly, so that no later access can run out of bounds.
    pub(super) fn new(
        shape: Vec<usize>,
        dtype: DType,
        fortran_order: bool,
        data: Vec<u8>,
    ) -> Result<NdArray, NumpyError> {
        let count = shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d));
        let needed = count.and_then(|c| c.checked_mul(dtype.itemsize));
        if needed != Some(data.len()) {
            return Err(NumpyError::DataSize {
                len: data.len(),
                shape: python_shape(&shape),
                dtype: dtype.describe(),
                needed: needed.map_or("more than fits in memory".into(), |n| n.to_string()),
            });
        }
        Ok(NdArray { shape, dtype, fortran_order, data })
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Bytes of element data.
    pub(super) fn data_len(&self) -> usize {
        self.data.len()
    }

    /// The values as float32 in C (row-major) order; float16, float32 and float64 are accepted.
    pub fn to_f32(&self) -> Result<Vec<f32>, NumpyError> {
        Ok(self.to_f64()?.into_iter().map(|v| v as f32).collect())
    }

    /// The values as float64 in C order; float16, float32 and float64 are accepted.
    pub fn to_f64(&self) -> Result<Vec<f64>, NumpyError> {
        if !self.dtype.is_float() {
            return Err(NumpyError::NotFloat(self.dtype.describe()));
        }
        Ok(self.c_order_elements().map(|e| self.float_at(e)).collect())
    }

    /// The values as i64 in C order; signed, unsigned and bool arrays of up to 8 bytes are accepted.
    pub fn to_i64(&self) -> Result<Vec<i64>, NumpyError> {
        let d = &self.dtype;
        let integer =
            !d.structured && matches!((d.kind, d.itemsize), ('i' | 'u', 1 | 2 | 4 | 8) | ('b', 1));
        if !integer {
            return Err(NumpyError::NotInteger(d.describe()));
        }
        self.c_order_elements().map(|e| self.int_at(e)).collect()
    }

    /// The text of a 0-d numpy string (`numpy.str_` or `numpy.bytes_`), trailing NULs removed.
    pub fn text(&self) -> Option<String> {
        if !self.shape.is_empty() || self.dtype.structured {
            return None;
        }
        match self.dtype.kind {
            'U' => {
                let big = self.dtype.byte_order == ByteOrder::Big;
                let chars: Option<String> = self
                    .data
                    .chunks_exact(4)
                    .map(|c| {
                        let b = [c[0], c[1], c[2], c[3]];
                        char::from_u32(if big {
                            u32::from_be_bytes(b)
                        } else {
                            u32::from_le_bytes(b)
                        })
                    })
                    .collect();
                chars.map(|s| s.trim_end_matches('\0').to_string())
            }
            'S' => String::from_utf8(self.data.clone())
                .ok()
                .map(|s| s.trim_end_matches('\0').to_string()),
            _ => None,
        }
    }

    /// Element indices into the stored data, visited in C order whatever the storage order.
    fn c_order_elements(&self) -> Box<dyn Iterator<Item = usize> + '_> {
        let n = self.len();
        if !self.fortran_order || self.shape.len() < 2 {
            return Box::new(0..n);
        }
        // Fortran strides: the first axis varies fastest.
        let mut strides = vec![1usize; self.shape.len()];
        for k in 1..self.shape.len() {
            strides[k] = strides[k - 1] * self.shape[k - 1];
        }
        Box::new((0..n).map(move |c_index| {
            let mut rest = c_index;
            let mut f_index = 0;
            for k in (0..self.shape.len()).rev() {
                f_index += (rest % self.shape[k]) * strides[k];
                rest /= self.shape[k];
            }
            f_index
        }))
    }

    fn element(&self, e: usize) -> &[u8] {
        let size = self.dtype.itemsize;
        &self.data[e * size..(e + 1) * size]
    }

    /// The element's bytes in little-endian order.
    fn element_le<const N: usize>(&self, e: usize) -> [u8; N] {
        let mut b: [u8; N] =
            self.element(e).try_into().expect("element size checked by the caller");
        if self.dtype.byte_order == ByteOrder::Big {
            b.reverse();
        }
        b
    }

    fn float_at(&self, e: usize) -> f64 {
        match self.dtype.itemsize {
            2 => half::f16::from_le_bytes(self.element_le::<2>(e)).to_f64(),
            4 => f32::from_le_bytes(self.element_le::<4>(e)) as f64,
            _ => f64::from_le_bytes(self.element_le::<8>(e)),
        }
    }

    fn int_at(&self, e: usize) -> Result<i64, NumpyError> {
        let signed = self.dtype.kind == 'i';
        Ok(match (self.dtype.itemsize, signed) {
            (1, true) => self.element(e)[0] as i8 as i64,
            (1, false) => self.element(e)[0] as i64,
            (2, true) => i16::from_le_bytes(self.element_le::<2>(e)) as i64,
            (2, false) => u16::from_le_bytes(self.element_le::<2>(e)) as i64,
            (4, true) => i32::from_le_bytes(self.element_le::<4>(e)) as i64,
            (4, false) => u32::from_le_bytes(self.element_le::<4>(e)) as i64,
            (_, true) => i64::from_le_bytes(self.element_le::<8>(e)),
            (_, false) => {
                let v = u64::from_le_bytes(self.element_le::<8>(e));
                i64::try_from(v).map_err(|_| NumpyError::TooLarge(v))?
            }
        })
    }
}
