//! A small MATLAB v5 `.mat` reader: numeric, logical, char, cell and struct arrays, plain or
//! `miCOMPRESSED`. Written here because the `matfile` crate reads numeric arrays only (no cells
//! or structs), and the RGB-D Scenes boxes are a cell of struct arrays.
//!
//! Every length and offset from the file is checked; corrupt input is an error, never a panic.
//! Sparse, object and function arrays are rejected with an error naming the class.

use flate2::read::ZlibDecoder;
use std::io::Read;
use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum MatError {
    #[error("not a MATLAB v5 file: {0}")]
    Header(String),
    #[error("corrupt data at byte {offset}: {reason}")]
    Corrupt { offset: usize, reason: String },
    #[error("unsupported: {0}")]
    Unsupported(String),
}

/// One MATLAB value. Dimensions are MATLAB's (column-major, at least two).
#[derive(Debug, Clone, PartialEq)]
pub enum MatValue {
    /// Any numeric or logical class, converted to f64 (the real part; imaginary parts dropped).
    Numeric {
        dims: Vec<usize>,
        data: Vec<f64>,
    },
    Char {
        dims: Vec<usize>,
        text: String,
    },
    Cell {
        dims: Vec<usize>,
        items: Vec<MatValue>,
    },
    /// `elems[i]` are the field values of element `i` (column-major), in `fields` order.
    Struct {
        dims: Vec<usize>,
        fields: Vec<String>,
        elems: Vec<Vec<MatValue>>,
    },
}

impl MatValue {
    pub fn dims(&self) -> &[usize] {
        match self {
            MatValue::Numeric { dims, .. }
            | MatValue::Char { dims, .. }
            | MatValue::Cell { dims, .. }
            | MatValue::Struct { dims, .. } => dims,
        }
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.dims().iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// A numeric scalar (or the first element of a numeric array).
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            MatValue::Numeric { data, .. } => data.first().copied(),
            _ => None,
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match self {
            MatValue::Char { text, .. } => Some(text),
            _ => None,
        }
    }

    /// Field `name` of struct element `i`.
    pub fn field(&self, i: usize, name: &str) -> Option<&MatValue> {
        match self {
            MatValue::Struct { fields, elems, .. } => {
                let f = fields.iter().position(|f| f == name)?;
                elems.get(i)?.get(f)
            }
            _ => None,
        }
    }
}

/// Decompressed bytes allowed per file (a zip bomb stops here).
const MAX_DECOMPRESSED: u64 = 512 << 20;
/// Nesting of cells/structs allowed.
const MAX_DEPTH: usize = 32;
/// Elements a struct array without fields may have (each costs memory and reads nothing).
const MAX_EMPTY_STRUCT: usize = 1 << 16;

// data types
const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_INT64: u32 = 12;
const MI_UINT64: u32 = 13;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;
const MI_UTF8: u32 = 16;
const MI_UTF16: u32 = 17;
const MI_UTF32: u32 = 18;

// array classes
const MX_CELL: u8 = 1;
const MX_STRUCT: u8 = 2;
const MX_OBJECT: u8 = 3;
const MX_CHAR: u8 = 4;
const MX_SPARSE: u8 = 5;

/// Reads every top-level variable of a v5 file: `(name, value)` in file order.
pub fn read_mat(bytes: &[u8]) -> Result<Vec<(String, MatValue)>, MatError> {
    if bytes.len() < 128 {
        return Err(MatError::Header("shorter than the 128-byte header".into()));
    }
    if bytes.starts_with(b"MATLAB 7.3") {
        return Err(MatError::Unsupported(
            "MATLAB 7.3 (HDF5) files; save with -v7 or -v6".into(),
        ));
    }
    let big = match &bytes[126..128] {
        b"IM" => false,
        b"MI" => true,
        _ => return Err(MatError::Header("no IM/MI endian indicator".into())),
    };
    let mut out = Vec::new();
    let mut r = Reader {
        b: bytes,
        pos: 128,
        big,
        base: 0,
    };
    while r.pos + 8 <= bytes.len() {
        let (ty, data) = r.element()?;
        match ty {
            MI_COMPRESSED => {
                let mut dec = Vec::new();
                ZlibDecoder::new(data)
                    .take(MAX_DECOMPRESSED + 1)
                    .read_to_end(&mut dec)
                    .map_err(|e| r.corrupt(format!("zlib: {e}")))?;
                if dec.len() as u64 > MAX_DECOMPRESSED {
                    return Err(r.corrupt("decompressed variable exceeds 512 MiB".into()));
                }
                let mut inner = Reader {
                    b: &dec,
                    pos: 0,
                    big,
                    base: r.pos,
                };
                let (ty, data) = inner.element()?;
                if ty != MI_MATRIX {
                    return Err(
                        inner.corrupt(format!("compressed element holds type {ty}, not miMATRIX"))
                    );
                }
                out.push(inner.matrix(data, 0)?);
            }
            MI_MATRIX => out.push(r.sub(data).matrix(data, 0)?),
            _ => {} // other top-level elements carry nothing we read
        }
    }
    Ok(out)
}

/// Finds variable `name`.
pub fn read_variable(bytes: &[u8], name: &str) -> Result<MatValue, MatError> {
    read_mat(bytes)?
        .into_iter()
        .find(|(n, _)| n == name)
        .map(|(_, v)| v)
        .ok_or_else(|| MatError::Header(format!("no variable `{name}`")))
}

struct Reader<'a> {
    b: &'a [u8],
    pos: usize,
    big: bool,
    /// Offset of this buffer in the file, for messages (approximate inside compressed data).
    base: usize,
}

impl<'a> Reader<'a> {
    fn corrupt(&self, reason: String) -> MatError {
        MatError::Corrupt {
            offset: self.base + self.pos,
            reason,
        }
    }

    fn sub(&self, data: &'a [u8]) -> Reader<'a> {
        Reader {
            b: data,
            pos: 0,
            big: self.big,
            base: self.base + self.pos,
        }
    }

    fn u32_at(&self, at: usize) -> Result<u32, MatError> {
        let s = self
            .b
            .get(at..at + 4)
            .ok_or_else(|| self.corrupt("unexpected end of data".into()))?;
        let a = [s[0], s[1], s[2], s[3]];
        Ok(if self.big {
            u32::from_be_bytes(a)
        } else {
            u32::from_le_bytes(a)
        })
    }

    /// Next data element: `(type, payload)`; the position moves past its padding.
    fn element(&mut self) -> Result<(u32, &'a [u8]), MatError> {
        let first = self.u32_at(self.pos)?;
        // small element: size in the upper half of the first word (in file byte order)
        // (read in the file's byte order, the upper half is the size in both orders)
        let (small_ty, small_n) = (first & 0xffff, first >> 16);
        if small_n != 0 {
            if small_n > 4 {
                return Err(self.corrupt(format!("small element of {small_n} bytes")));
            }
            let start = self.pos + 4;
            let data = self
                .b
                .get(start..start + small_n as usize)
                .ok_or_else(|| self.corrupt("unexpected end of data".into()))?;
            self.pos += 8;
            return Ok((small_ty, data));
        }
        let ty = first;
        let n = self.u32_at(self.pos + 4)? as usize;
        let start = self.pos + 8;
        let data = start
            .checked_add(n)
            .and_then(|end| self.b.get(start..end))
            .ok_or_else(|| self.corrupt(format!("element of {n} bytes runs past the end")))?;
        // compressed elements are not padded; all others are to 8 bytes
        let padded = if ty == MI_COMPRESSED {
            n
        } else {
            n.div_ceil(8) * 8
        };
        self.pos = start.saturating_add(padded).min(self.b.len());
        Ok((ty, data))
    }

    fn expect(&mut self, want: &[u32], what: &str) -> Result<&'a [u8], MatError> {
        let (ty, data) = self.element()?;
        if !want.contains(&ty) {
            return Err(self.corrupt(format!("{what}: data type {ty}")));
        }
        Ok(data)
    }

    fn ints(&self, ty: u32, data: &[u8]) -> Result<Vec<i64>, MatError> {
        Ok(self
            .numbers(ty, data)?
            .into_iter()
            .map(|v| v as i64)
            .collect())
    }

    /// The numbers of a numeric element, as f64.
    fn numbers(&self, ty: u32, data: &[u8]) -> Result<Vec<f64>, MatError> {
        let size = match ty {
            MI_INT8 | MI_UINT8 => 1,
            MI_INT16 | MI_UINT16 => 2,
            MI_INT32 | MI_UINT32 | MI_SINGLE => 4,
            MI_DOUBLE | MI_INT64 | MI_UINT64 => 8,
            _ => return Err(self.corrupt(format!("data type {ty} is not numeric"))),
        };
        if !data.len().is_multiple_of(size) {
            return Err(self.corrupt(format!("{} bytes of {size}-byte numbers", data.len())));
        }
        let big = self.big;
        Ok(data
            .chunks_exact(size)
            .map(|c| {
                let mut a = [0u8; 8];
                if big {
                    // right-align then read big-endian
                    a[8 - size..].copy_from_slice(c);
                } else {
                    a[..size].copy_from_slice(c);
                }
                let u = if big {
                    u64::from_be_bytes(a)
                } else {
                    u64::from_le_bytes(a)
                };
                match ty {
                    MI_INT8 => u as u8 as i8 as f64,
                    MI_UINT8 => u as u8 as f64,
                    MI_INT16 => u as u16 as i16 as f64,
                    MI_UINT16 => u as u16 as f64,
                    MI_INT32 => u as u32 as i32 as f64,
                    MI_UINT32 => u as u32 as f64,
                    MI_SINGLE => f32::from_bits(u as u32) as f64,
                    MI_DOUBLE => f64::from_bits(u),
                    MI_INT64 => u as i64 as f64,
                    _ => u as f64,
                }
            })
            .collect())
    }

    /// Parses the sub-elements of one miMATRIX payload; returns `(name, value)`.
    fn matrix(&mut self, data: &'a [u8], depth: usize) -> Result<(String, MatValue), MatError> {
        if depth > MAX_DEPTH {
            return Err(self.corrupt(format!("nesting deeper than {MAX_DEPTH}")));
        }
        let mut r = self.sub(data);
        if data.is_empty() {
            // an empty miMATRIX is how MATLAB writes `[]` inside cells and structs
            return Ok((
                String::new(),
                MatValue::Numeric {
                    dims: vec![0, 0],
                    data: Vec::new(),
                },
            ));
        }
        let flags = r.expect(&[MI_UINT32], "array flags")?;
        if flags.len() < 8 {
            return Err(r.corrupt("array flags shorter than 8 bytes".into()));
        }
        let f0 = r.sub(flags).u32_at(0)?;
        let class = (f0 & 0xff) as u8;
        let complex = f0 & 0x800 != 0;
        let (dty, ddata) = r.element()?;
        let dims: Vec<usize> = r
            .ints(dty, ddata)?
            .into_iter()
            .map(|d| usize::try_from(d).map_err(|_| r.corrupt(format!("negative dimension {d}"))))
            .collect::<Result<_, _>>()?;
        if dims.len() < 2 {
            return Err(r.corrupt(format!("{} dimensions", dims.len())));
        }
        let count = dims
            .iter()
            .try_fold(1usize, |a, &d| a.checked_mul(d))
            .filter(|&c| c <= MAX_DECOMPRESSED as usize)
            .ok_or_else(|| r.corrupt(format!("dimensions {dims:?} too large")))?;
        let name_bytes = r.expect(&[MI_INT8, MI_UINT8], "array name")?;
        let name = String::from_utf8_lossy(name_bytes).into_owned();
        let value = match class {
            MX_CELL => {
                let mut items = Vec::with_capacity(count.min(1 << 16));
                for _ in 0..count {
                    let d = r.expect(&[MI_MATRIX], "cell element")?;
                    items.push(r.matrix(d, depth + 1)?.1);
                }
                MatValue::Cell { dims, items }
            }
            MX_STRUCT => {
                let len_el = r.expect(&[MI_INT32], "field name length")?;
                let name_len = r.ints(MI_INT32, len_el)?.first().copied().unwrap_or(0);
                let name_len = usize::try_from(name_len)
                    .ok()
                    .filter(|&l| l > 0)
                    .ok_or_else(|| r.corrupt(format!("field name length {name_len}")))?;
                let names = r.expect(&[MI_INT8, MI_UINT8], "field names")?;
                if names.len() % name_len != 0 {
                    return Err(r.corrupt(format!(
                        "{} bytes of {name_len}-byte field names",
                        names.len()
                    )));
                }
                let fields: Vec<String> = names
                    .chunks_exact(name_len)
                    .map(|c| {
                        let end = c.iter().position(|&b| b == 0).unwrap_or(c.len());
                        String::from_utf8_lossy(&c[..end]).into_owned()
                    })
                    .collect();
                // A struct array without fields reads nothing per element: its dimensions
                // alone would make the loop below allocate without bound (found by fuzzing:
                // 876 bytes asked for 6 GB).
                if fields.is_empty() && count > MAX_EMPTY_STRUCT {
                    return Err(
                        r.corrupt(format!("struct array of {count} elements without fields"))
                    );
                }
                let mut elems = Vec::with_capacity(count.min(1 << 16));
                for _ in 0..count {
                    let mut vals = Vec::with_capacity(fields.len());
                    for _ in &fields {
                        let d = r.expect(&[MI_MATRIX], "struct field")?;
                        vals.push(r.matrix(d, depth + 1)?.1);
                    }
                    elems.push(vals);
                }
                MatValue::Struct {
                    dims,
                    fields,
                    elems,
                }
            }
            MX_CHAR => {
                let (ty, d) = r.element()?;
                let units: Vec<u32> = match ty {
                    MI_UTF8 | MI_UINT8 | MI_INT8 => {
                        // UTF-8 text: decode whole, then treat chars as the units
                        String::from_utf8_lossy(d)
                            .chars()
                            .map(|c| c as u32)
                            .collect()
                    }
                    MI_UINT16 | MI_UTF16 => {
                        let v = r.numbers(MI_UINT16, d)?;
                        let u16s: Vec<u16> = v.into_iter().map(|x| x as u16).collect();
                        char::decode_utf16(u16s)
                            .map(|c| c.unwrap_or(char::REPLACEMENT_CHARACTER) as u32)
                            .collect()
                    }
                    MI_UTF32 | MI_UINT32 | MI_INT32 => r
                        .numbers(MI_UINT32, d)?
                        .into_iter()
                        .map(|x| x as u32)
                        .collect(),
                    _ => return Err(r.corrupt(format!("char data of type {ty}"))),
                };
                MatValue::Char {
                    text: char_matrix_text(&dims, &units),
                    dims,
                }
            }
            MX_SPARSE => return Err(MatError::Unsupported("sparse arrays".into())),
            MX_OBJECT => return Err(MatError::Unsupported("object arrays".into())),
            6..=15 => {
                let (ty, d) = r.element()?;
                let data = r.numbers(ty, d)?;
                if data.len() != count {
                    return Err(
                        r.corrupt(format!("{} numbers for dimensions {dims:?}", data.len()))
                    );
                }
                if complex {
                    // the imaginary part follows; read it to validate, then drop it
                    let (ty, d) = r.element()?;
                    r.numbers(ty, d)?;
                }
                MatValue::Numeric { dims, data }
            }
            c => return Err(MatError::Unsupported(format!("array class {c}"))),
        };
        Ok((name, value))
    }
}

/// A column-major char matrix as text: rows joined by `\n` (a 1xN char is just the string).
fn char_matrix_text(dims: &[usize], units: &[u32]) -> String {
    let rows = dims.first().copied().unwrap_or(0);
    let cols: usize = dims.iter().skip(1).product();
    let ch = |u: u32| char::from_u32(u).unwrap_or(char::REPLACEMENT_CHARACTER);
    if rows <= 1 || rows.checked_mul(cols) != Some(units.len()) {
        return units.iter().map(|&u| ch(u)).collect();
    }
    let mut out = String::new();
    for r in 0..rows {
        if r > 0 {
            out.push('\n');
        }
        for c in 0..cols {
            out.push(ch(units[c * rows + r]));
        }
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A tiny v5 writer for tests: builds elements as MATLAB lays them out.
    pub fn elem(ty: u32, data: &[u8]) -> Vec<u8> {
        let mut v = Vec::new();
        v.extend_from_slice(&ty.to_le_bytes());
        v.extend_from_slice(&(data.len() as u32).to_le_bytes());
        v.extend_from_slice(data);
        while !v.len().is_multiple_of(8) {
            v.push(0);
        }
        v
    }

    fn head(class: u8, dims: &[i32], name: &str) -> Vec<u8> {
        let mut v = elem(MI_UINT32, &[class, 0, 0, 0, 0, 0, 0, 0]);
        let d: Vec<u8> = dims.iter().flat_map(|x| x.to_le_bytes()).collect();
        v.extend(elem(MI_INT32, &d));
        v.extend(elem(MI_INT8, name.as_bytes()));
        v
    }

    pub fn double(name: &str, x: f64) -> Vec<u8> {
        let mut v = head(6, &[1, 1], name);
        v.extend(elem(MI_DOUBLE, &x.to_le_bytes()));
        elem(MI_MATRIX, &v)
    }

    /// A double stored as uint8 in a small element, as MATLAB compresses integers.
    pub fn small_u8(x: u8) -> Vec<u8> {
        let mut v = head(6, &[1, 1], "");
        v.extend_from_slice(&(MI_UINT8 | (1 << 16)).to_le_bytes());
        v.extend_from_slice(&[x, 0, 0, 0]);
        elem(MI_MATRIX, &v)
    }

    pub fn chars(s: &str) -> Vec<u8> {
        let mut v = head(4, &[1, s.len() as i32], "");
        v.extend(elem(MI_UTF8, s.as_bytes()));
        elem(MI_MATRIX, &v)
    }

    pub fn cell(name: &str, items: &[Vec<u8>]) -> Vec<u8> {
        let mut v = head(1, &[1, items.len() as i32], name);
        for i in items {
            v.extend_from_slice(i);
        }
        elem(MI_MATRIX, &v)
    }

    /// `elems[i][f]` already-encoded field values.
    pub fn structs(fields: &[&str], elems: &[Vec<Vec<u8>>]) -> Vec<u8> {
        let mut v = head(2, &[1, elems.len() as i32], "");
        v.extend_from_slice(&(MI_INT32 | (4 << 16)).to_le_bytes());
        v.extend_from_slice(&32i32.to_le_bytes());
        let mut names = Vec::new();
        for f in fields {
            let mut b = f.as_bytes().to_vec();
            b.resize(32, 0);
            names.extend(b);
        }
        v.extend(elem(MI_INT8, &names));
        for e in elems {
            for f in e {
                v.extend_from_slice(f);
            }
        }
        elem(MI_MATRIX, &v)
    }

    pub fn empty() -> Vec<u8> {
        elem(MI_MATRIX, &[])
    }

    pub fn file(vars: &[Vec<u8>], compress: bool) -> Vec<u8> {
        let mut out = b"MATLAB 5.0 MAT-file, test".to_vec();
        out.resize(124, b' ');
        out.extend_from_slice(&0x0100u16.to_le_bytes());
        out.extend_from_slice(b"IM");
        for v in vars {
            if compress {
                use flate2::{Compression, write::ZlibEncoder};
                use std::io::Write;
                let mut e = ZlibEncoder::new(Vec::new(), Compression::default());
                e.write_all(v).unwrap();
                let z = e.finish().unwrap();
                out.extend_from_slice(&MI_COMPRESSED.to_le_bytes());
                out.extend_from_slice(&(z.len() as u32).to_le_bytes());
                out.extend(z);
            } else {
                out.extend_from_slice(v);
            }
        }
        out
    }

    fn sample(compress: bool) -> Vec<u8> {
        let s = structs(
            &["category", "top"],
            &[
                vec![chars("cap"), small_u8(7)],
                vec![chars("soda_can"), double("", 300.5)],
            ],
        );
        file(&[double("x", 2.5), cell("c", &[s, empty()])], compress)
    }

    #[test]
    fn reads_cells_of_structs_plain_and_compressed() {
        for compress in [false, true] {
            let vars = read_mat(&sample(compress)).unwrap();
            assert_eq!(vars.len(), 2);
            assert_eq!(vars[0].0, "x");
            assert_eq!(vars[0].1.as_f64(), Some(2.5));
            let MatValue::Cell { dims, items } = &vars[1].1 else {
                panic!("not a cell")
            };
            assert_eq!(dims, &[1, 2]);
            assert_eq!(items[0].len(), 2);
            assert_eq!(items[0].field(0, "category").unwrap().as_str(), Some("cap"));
            assert_eq!(items[0].field(0, "top").unwrap().as_f64(), Some(7.0));
            assert_eq!(
                items[0].field(1, "category").unwrap().as_str(),
                Some("soda_can")
            );
            assert_eq!(items[0].field(1, "top").unwrap().as_f64(), Some(300.5));
            assert!(items[0].field(2, "top").is_none());
            assert!(items[1].is_empty());
        }
    }

    #[test]
    fn corrupt_input_is_an_error_not_a_panic() {
        for compress in [false, true] {
            let good = sample(compress);
            // every truncation
            for n in 0..good.len() {
                let _ = read_mat(&good[..n]);
            }
            // every single-byte corruption, a few values each
            for i in 128..good.len() {
                for v in [0u8, 0xff, 0x7f, 0x10] {
                    let mut b = good.clone();
                    b[i] = v;
                    let _ = read_mat(&b);
                }
            }
        }
        assert!(read_mat(b"short").is_err());
        let mut h = vec![b' '; 128];
        h[126] = b'X';
        assert!(matches!(read_mat(&h), Err(MatError::Header(_))));
    }

    #[test]
    fn char_matrix_rows() {
        // 2x3 ['abc';'def'] column-major: a d b e c f
        let u: Vec<u32> = "adbecf".chars().map(|c| c as u32).collect();
        assert_eq!(char_matrix_text(&[2, 3], &u), "abc\ndef");
    }
}
