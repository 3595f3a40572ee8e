//! Minimal MATLAB v5 MAT-file writer (uncompressed) and reader for the Washington RGB-D
//! Scenes `bboxes` variable: a 1xN cell of 1xK struct arrays with fields `category` (char),
//! `instance`, `top`, `bottom`, `left`, `right` (double; pixels 1-based, inclusive).
//!
//! The element layout follows the real `desk_1.mat`: chars as miUTF8, integer-valued doubles
//! stored as MATLAB does, in the smallest unsigned type that holds them (small-element form),
//! field names 9 bytes each, frames without boxes as an empty (0-byte) miMATRIX (`[]`). The reader accepts any numeric storage type and miUTF8 / miUINT16
//! chars, but not compressed elements (pass the inflated bytes).

use crate::SynthError;

const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_MATRIX: u32 = 14;
const MI_UTF8: u32 = 16;
const MX_CELL: u32 = 1;
const MX_STRUCT: u32 = 2;
const MX_CHAR: u32 = 4;
const MX_DOUBLE: u32 = 6;

/// One box of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct MatBox {
    pub category: String,
    pub instance: f64,
    pub top: f64,
    pub bottom: f64,
    pub left: f64,
    pub right: f64,
}

const FIELDS: [&str; 6] = ["category", "instance", "top", "bottom", "left", "right"];

fn element(out: &mut Vec<u8>, ty: u32, data: &[u8]) {
    if data.len() <= 4 && ty != MI_MATRIX {
        out.extend_from_slice(&(ty | ((data.len() as u32) << 16)).to_le_bytes());
        let mut d = [0u8; 4];
        d[..data.len()].copy_from_slice(data);
        out.extend_from_slice(&d);
        return;
    }
    out.extend_from_slice(&ty.to_le_bytes());
    out.extend_from_slice(&(data.len() as u32).to_le_bytes());
    out.extend_from_slice(data);
    while !out.len().is_multiple_of(8) {
        out.push(0);
    }
}

fn matrix_head(class: u32, dims: [u32; 2], name: &str) -> Vec<u8> {
    let mut b = Vec::new();
    let mut flags = Vec::new();
    flags.extend_from_slice(&class.to_le_bytes());
    flags.extend_from_slice(&0u32.to_le_bytes());
    element(&mut b, MI_UINT32, &flags);
    let mut d = Vec::new();
    d.extend_from_slice(&dims[0].to_le_bytes());
    d.extend_from_slice(&dims[1].to_le_bytes());
    element(&mut b, MI_INT32, &d);
    if name.is_empty() {
        // MATLAB writes an empty name as a full 8-byte tag with no data
        b.extend_from_slice(&MI_INT8.to_le_bytes());
        b.extend_from_slice(&0u32.to_le_bytes());
    } else {
        element(&mut b, MI_INT8, name.as_bytes());
    }
    b
}

fn matrix(out: &mut Vec<u8>, body: &[u8]) {
    element(out, MI_MATRIX, body);
}

fn double(v: f64) -> Vec<u8> {
    let mut b = matrix_head(MX_DOUBLE, [1, 1], "");
    if (0.0..=255.0).contains(&v) && v.fract() == 0.0 {
        element(&mut b, MI_UINT8, &[v as u8]);
    } else if (0.0..=65535.0).contains(&v) && v.fract() == 0.0 {
        element(&mut b, MI_UINT16, &(v as u16).to_le_bytes());
    } else {
        element(&mut b, MI_DOUBLE, &v.to_le_bytes());
    }
    let mut out = Vec::new();
    matrix(&mut out, &b);
    out
}

fn chars(s: &str) -> Vec<u8> {
    let mut b = matrix_head(MX_CHAR, [1, s.len() as u32], "");
    element(&mut b, MI_UTF8, s.as_bytes());
    let mut out = Vec::new();
    matrix(&mut out, &b);
    out
}

/// The bytes of a MAT file holding `bboxes`, one cell per frame.
pub fn write_bboxes(frames: &[Vec<MatBox>]) -> Vec<u8> {
    let mut out = Vec::with_capacity(4096);
    let mut text = b"MATLAB 5.0 MAT-file, Platform: GLNXA64, Created by: depthflow-synth".to_vec();
    text.resize(116, b' ');
    out.extend_from_slice(&text);
    out.extend_from_slice(&[b' '; 8]);
    out.extend_from_slice(&0x0100u16.to_le_bytes());
    out.extend_from_slice(b"IM");
    let mut cell = matrix_head(MX_CELL, [1, frames.len() as u32], "bboxes");
    for boxes in frames {
        if boxes.is_empty() {
            // as MATLAB writes `[]`, and as the real files hold frames without objects
            matrix(&mut cell, &[]);
            continue;
        }
        let mut st = matrix_head(MX_STRUCT, [1, boxes.len() as u32], "");
        let flen = 9usize;
        element(&mut st, MI_INT32, &(flen as u32).to_le_bytes());
        let mut names = vec![0u8; flen * FIELDS.len()];
        for (k, f) in FIELDS.iter().enumerate() {
            names[k * flen..k * flen + f.len()].copy_from_slice(f.as_bytes());
        }
        element(&mut st, MI_INT8, &names);
        for b in boxes {
            st.extend_from_slice(&chars(&b.category));
            for v in [b.instance, b.top, b.bottom, b.left, b.right] {
                st.extend_from_slice(&double(v));
            }
        }
        matrix(&mut cell, &st);
    }
    matrix(&mut out, &cell);
    out
}

/// A parsed MAT array (only what `bboxes` needs).
#[derive(Debug, Clone, PartialEq)]
pub enum MatValue {
    Cell(Vec<MatValue>),
    Struct {
        fields: Vec<String>,
        /// Elements in column-major order, each with one value per field.
        elems: Vec<Vec<MatValue>>,
    },
    Char(String),
    Num(Vec<f64>),
}

struct Rd<'a> {
    b: &'a [u8],
    p: usize,
}

fn err(s: impl Into<String>) -> SynthError {
    SynthError::Mat(s.into())
}

impl<'a> Rd<'a> {
    fn u32(&mut self) -> Result<u32, SynthError> {
        let s = self
            .b
            .get(self.p..self.p + 4)
            .ok_or_else(|| err(format!("truncated at byte {}", self.p)))?;
        self.p += 4;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }
    /// Next element: (type, data).
    fn elem(&mut self) -> Result<(u32, &'a [u8]), SynthError> {
        let tag = self.u32()?;
        if tag >> 16 != 0 {
            let n = (tag >> 16) as usize;
            if n > 4 {
                return Err(err(format!("small element of {n} bytes at {}", self.p)));
            }
            let d = self
                .b
                .get(self.p..self.p + n)
                .ok_or_else(|| err("truncated small element"))?;
            self.p += 4;
            return Ok((tag & 0xffff, d));
        }
        let n = self.u32()? as usize;
        let d = self
            .b
            .get(self.p..self.p.saturating_add(n))
            .ok_or_else(|| {
                err(format!(
                    "element of {n} bytes at {} runs past the end",
                    self.p
                ))
            })?;
        self.p += n;
        if tag != MI_MATRIX {
            self.p = self.p.div_ceil(8) * 8;
        }
        Ok((tag, d))
    }
}

fn nums(ty: u32, d: &[u8]) -> Result<Vec<f64>, SynthError> {
    let w = match ty {
        MI_INT8 | MI_UINT8 => 1,
        MI_INT16 | MI_UINT16 => 2,
        MI_INT32 | MI_UINT32 | MI_SINGLE => 4,
        MI_DOUBLE => 8,
        _ => return Err(err(format!("numeric data of type {ty}"))),
    };
    Ok(d.chunks_exact(w)
        .map(|c| match ty {
            MI_INT8 => c[0] as i8 as f64,
            MI_UINT8 => c[0] as f64,
            MI_INT16 => i16::from_le_bytes([c[0], c[1]]) as f64,
            MI_UINT16 => u16::from_le_bytes([c[0], c[1]]) as f64,
            MI_INT32 => i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64,
            MI_UINT32 => u32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64,
            MI_SINGLE => f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64,
            _ => f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]),
        })
        .collect())
}

/// Parses the body of one miMATRIX element; returns its name and value.
fn parse_matrix(body: &[u8], depth: usize) -> Result<(String, MatValue), SynthError> {
    if depth > 8 {
        return Err(err("nesting too deep"));
    }
    if body.is_empty() {
        // MATLAB stores an empty array ([]) as a miMATRIX of 0 bytes (desk_1.mat: frames
        // without objects).
        return Ok((String::new(), MatValue::Num(Vec::new())));
    }
    let mut r = Rd { b: body, p: 0 };
    let (_, flags) = r.elem()?;
    let class = flags
        .first()
        .copied()
        .ok_or_else(|| err("empty array flags"))? as u32;
    let (_, dims) = r.elem()?;
    let dims = nums(MI_INT32, dims)?;
    let count = dims.iter().product::<f64>().max(0.0) as usize;
    let (_, name) = r.elem()?;
    let name = String::from_utf8_lossy(name).into_owned();
    let value = match class {
        MX_CELL => {
            let mut v = Vec::with_capacity(count.min(1 << 16));
            for _ in 0..count {
                let (ty, d) = r.elem()?;
                if ty != MI_MATRIX {
                    return Err(err(format!("cell element of type {ty}")));
                }
                v.push(parse_matrix(d, depth + 1)?.1);
            }
            MatValue::Cell(v)
        }
        MX_STRUCT => {
            let (_, fl) = r.elem()?;
            let flen = nums(MI_INT32, fl)?.first().copied().unwrap_or(0.0) as usize;
            let (_, names) = r.elem()?;
            if flen == 0 {
                return Err(err("struct field name length 0"));
            }
            let fields: Vec<String> = names
                .chunks(flen)
                .map(|c| {
                    let e = c.iter().position(|&b| b == 0).unwrap_or(c.len());
                    String::from_utf8_lossy(&c[..e]).into_owned()
                })
                .collect();
            let mut elems = Vec::new();
            for _ in 0..count {
                let mut vals = Vec::new();
                for _ in &fields {
                    let (ty, d) = r.elem()?;
                    if ty != MI_MATRIX {
                        return Err(err(format!("struct field of type {ty}")));
                    }
                    vals.push(parse_matrix(d, depth + 1)?.1);
                }
                elems.push(vals);
            }
            MatValue::Struct { fields, elems }
        }
        MX_CHAR => {
            let (ty, d) = if count == 0 && r.p >= body.len() {
                (MI_UTF8, &[][..])
            } else {
                r.elem()?
            };
            let s = match ty {
                MI_UTF8 | MI_INT8 | MI_UINT8 => String::from_utf8_lossy(d).into_owned(),
                MI_UINT16 => {
                    let u: Vec<u16> = d
                        .chunks_exact(2)
                        .map(|c| u16::from_le_bytes([c[0], c[1]]))
                        .collect();
                    String::from_utf16_lossy(&u)
                }
                _ => return Err(err(format!("char data of type {ty}"))),
            };
            MatValue::Char(s)
        }
        _ => {
            let (ty, d) = if count == 0 && r.p >= body.len() {
                (MI_DOUBLE, &[][..])
            } else {
                r.elem()?
            };
            MatValue::Num(nums(ty, d)?)
        }
    };
    Ok((name, value))
}

/// Reads the variable `name` of an uncompressed MAT v5 file.
pub fn read_variable(bytes: &[u8], name: &str) -> Result<MatValue, SynthError> {
    if bytes.len() < 128 || &bytes[126..128] != b"IM" {
        return Err(err("not a little-endian MAT v5 file"));
    }
    let mut r = Rd { b: bytes, p: 128 };
    while r.p < bytes.len() {
        let (ty, d) = r.elem()?;
        if ty == MI_MATRIX {
            let (n, v) = parse_matrix(d, 0)?;
            if n == name {
                return Ok(v);
            }
        }
        r.p = r.p.div_ceil(8) * 8;
    }
    Err(err(format!("no variable `{name}`")))
}

/// Reads `bboxes` (see the module docs) from an uncompressed MAT v5 file.
pub fn read_bboxes(bytes: &[u8]) -> Result<Vec<Vec<MatBox>>, SynthError> {
    let MatValue::Cell(cells) = read_variable(bytes, "bboxes")? else {
        return Err(err("bboxes is not a cell"));
    };
    let mut out = Vec::new();
    for (i, c) in cells.iter().enumerate() {
        let mut frame = Vec::new();
        match c {
            MatValue::Struct { fields, elems } => {
                for e in elems {
                    let get = |f: &str| fields.iter().position(|x| x == f).and_then(|k| e.get(k));
                    let num = |f: &str| match get(f) {
                        Some(MatValue::Num(v)) => v
                            .first()
                            .copied()
                            .ok_or_else(|| err(format!("frame {i}: {f} empty"))),
                        _ => Err(err(format!("frame {i}: field {f} missing or not numeric"))),
                    };
                    let category = match get("category") {
                        Some(MatValue::Char(s)) => s.clone(),
                        _ => return Err(err(format!("frame {i}: category missing"))),
                    };
                    frame.push(MatBox {
                        category,
                        instance: num("instance")?,
                        top: num("top")?,
                        bottom: num("bottom")?,
                        left: num("left")?,
                        right: num("right")?,
                    });
                }
            }
            MatValue::Num(v) if v.is_empty() => {}
            _ => return Err(err(format!("frame {i}: not a struct array"))),
        }
        out.push(frame);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bboxes_round_trip() {
        let frames = vec![
            vec![
                MatBox {
                    category: "soda_can".into(),
                    instance: 6.0,
                    top: 257.0,
                    bottom: 300.0,
                    left: 1.0,
                    right: 640.0,
                },
                MatBox {
                    category: "cap".into(),
                    instance: 4.0,
                    top: 1.5,
                    bottom: 70000.0,
                    left: 3.0,
                    right: 4.0,
                },
            ],
            vec![],
        ];
        let b = write_bboxes(&frames);
        assert_eq!(b.len() % 8, 0);
        assert_eq!(read_bboxes(&b).unwrap(), frames);
    }
}
