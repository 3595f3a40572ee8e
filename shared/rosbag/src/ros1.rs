//! ROS 1 bags, format 2.0 (<http://wiki.ros.org/Bags/Format/2.0>): `#ROSBAG V2.0\n`, then
//! records, each `header_len: u32, header, data_len: u32, data` (little-endian), the header a
//! list of `len: u32, name=value` fields with `op` telling the record's kind. Messages and
//! the connections they refer to sit in chunks (uncompressed, `bz2` or `lz4` frames); index
//! records follow the chunks.
//!
//! The file is read front to back, one record at a time (a chunk is decompressed whole, one
//! at a time), and the index is not needed: a recording that was cut short (no index,
//! `index_pos` 0, a record ending past the end of the file) replays up to its last whole
//! record and then reports where and why it ends. The `rosbag` crate was not used: it maps
//! the file into memory (a file that shrinks while mapped is a SIGBUS), slices by the
//! header's `index_pos` unchecked (a panic on a truncated bag) and needs the index.

use crate::{DepthBag, RosbagError, is_depth_encoding, listing};
use depthflow_bag::{DepthFrame, ImageMsg, image_depth, intrinsics_from_k, namespace};
use depthflow_contract::Intrinsics;
use std::collections::BTreeMap;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

pub const MAGIC: &[u8] = b"#ROSBAG V2.0\n";
pub const IMAGE_TYPE: &str = "sensor_msgs/Image";
pub const CAMERA_INFO_TYPE: &str = "sensor_msgs/CameraInfo";

const OP_MSG_DATA: u8 = 0x02;
const OP_CHUNK: u8 = 0x05;
const OP_CONNECTION: u8 = 0x07;

/// Largest record header accepted (real ones are tens of bytes; a connection's is under
/// 1 KB): a corrupt length must not allocate GBs.
const HEADER_LIMIT: u32 = 1 << 20;
/// Largest record data, compressed or not, and largest decompressed chunk: room for an
/// 8192 x 8192 `32FC1` image, the largest the graph takes, and its neighbours.
const DATA_LIMIT: u32 = 8192 * 8192 * 4 + (64 << 20);

/// One record of interest.
enum Rec {
    Connection {
        id: u32,
        topic: String,
        kind: String,
    },
    Message {
        conn: u32,
        time_ns: u64,
        data: Vec<u8>,
    },
}

/// A front-to-back pass over the records, chunk contents included.
struct Stream {
    path: PathBuf,
    file: BufReader<std::fs::File>,
    pos: u64,
    len: u64,
    /// The records of the chunk being read, and where in it.
    chunk: Vec<u8>,
    chunk_pos: usize,
}

impl Stream {
    fn open(path: &Path) -> Result<Stream, RosbagError> {
        let err = |e: std::io::Error| RosbagError::file(path, e.to_string());
        let file = std::fs::File::open(path).map_err(err)?;
        let len = file.metadata().map_err(err)?.len();
        let mut file = BufReader::with_capacity(1 << 20, file);
        let mut magic = [0u8; 13];
        file.read_exact(&mut magic)
            .map_err(|_| RosbagError::file(path, "shorter than the ROS bag magic"))?;
        if magic != MAGIC {
            return Err(RosbagError::file(
                path,
                "not a ROS 1 bag (no `#ROSBAG V2.0` line)",
            ));
        }
        Ok(Stream {
            path: path.to_path_buf(),
            file,
            pos: MAGIC.len() as u64,
            len,
            chunk: Vec::new(),
            chunk_pos: 0,
        })
    }

    /// The next connection or message; `Ok(None)` at the end of the file; `Err(reason)` where
    /// the file is cut short or corrupt (the stream cannot go on past it).
    fn next(&mut self) -> Result<Option<Rec>, String> {
        loop {
            if self.chunk_pos < self.chunk.len() {
                let at = self.chunk_pos;
                let (header, data, next) = split_record(&self.chunk, at).map_err(|e| {
                    format!("chunk ending at byte {}: record at {at}: {e}", self.pos)
                })?;
                self.chunk_pos = next;
                let fields =
                    Fields::parse(header).map_err(|e| format!("chunk record at {at}: {e}"))?;
                if let Some(r) =
                    interpret(&fields, data).map_err(|e| format!("chunk record at {at}: {e}"))?
                {
                    return Ok(Some(r));
                }
                continue;
            }
            self.chunk.clear();
            self.chunk_pos = 0;
            if self.pos >= self.len {
                return Ok(None);
            }
            let start = self.pos;
            let header = self.read_len_prefixed(HEADER_LIMIT, "header")?;
            let fields =
                Fields::parse(&header).map_err(|e| format!("record at byte {start}: {e}"))?;
            let op = fields
                .op()
                .map_err(|e| format!("record at byte {start}: {e}"))?;
            match op {
                OP_CHUNK => {
                    let compression = fields.str("compression").unwrap_or("none").to_string();
                    let size = fields
                        .u32("size")
                        .ok_or_else(|| format!("chunk at byte {start}: no `size` field"))?;
                    if size > DATA_LIMIT {
                        return Err(format!(
                            "chunk at byte {start}: {size} bytes uncompressed is beyond the {DATA_LIMIT} accepted"
                        ));
                    }
                    let data = self.read_len_prefixed(DATA_LIMIT, "chunk")?;
                    self.chunk = decompress(&compression, &data, size)
                        .map_err(|e| format!("chunk at byte {start}: {e}"))?;
                }
                OP_MSG_DATA | OP_CONNECTION => {
                    let data = self.read_len_prefixed(DATA_LIMIT, "data")?;
                    if let Some(r) = interpret(&fields, &data)
                        .map_err(|e| format!("record at byte {start}: {e}"))?
                    {
                        return Ok(Some(r));
                    }
                }
                // The bag header (padded to 4 KB), index data, chunk info, and any kind a
                // later writer adds: skipped.
                _ => self.skip_len_prefixed()?,
            }
        }
    }

    fn read_u32(&mut self) -> Result<u32, String> {
        let mut b = [0u8; 4];
        self.file.read_exact(&mut b).map_err(|e| self.cut(e))?;
        self.pos += 4;
        Ok(u32::from_le_bytes(b))
    }

    fn read_len_prefixed(&mut self, limit: u32, what: &str) -> Result<Vec<u8>, String> {
        let at = self.pos;
        let n = self.read_u32()?;
        if n > limit {
            return Err(format!(
                "{what} at byte {at}: length {n} is beyond the {limit} accepted"
            ));
        }
        if self.pos + n as u64 > self.len {
            return Err(format!(
                "{what} at byte {at}: {n} bytes would end past the end of the file ({} bytes; truncated recording?)",
                self.len
            ));
        }
        let mut v = vec![0u8; n as usize];
        self.file.read_exact(&mut v).map_err(|e| self.cut(e))?;
        self.pos += n as u64;
        Ok(v)
    }

    fn skip_len_prefixed(&mut self) -> Result<(), String> {
        let at = self.pos;
        let n = self.read_u32()? as u64;
        if self.pos + n > self.len {
            return Err(format!(
                "record data at byte {at}: {n} bytes would end past the end of the file ({} bytes; truncated recording?)",
                self.len
            ));
        }
        self.file
            .seek(SeekFrom::Current(n as i64))
            .map_err(|e| e.to_string())?;
        self.pos += n;
        Ok(())
    }

    fn cut(&self, e: std::io::Error) -> String {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            format!(
                "the file ends inside a record at byte {} (truncated recording?)",
                self.pos
            )
        } else {
            format!("{}: {e}", self.path.display())
        }
    }
}

/// `header_len, header, data_len, data` at `at` of a chunk's records.
fn split_record(b: &[u8], at: usize) -> Result<(&[u8], &[u8], usize), String> {
    let take = |p: usize| -> Result<(usize, usize), String> {
        let n = b
            .get(p..p + 4)
            .ok_or("cut short")?
            .try_into()
            .map(u32::from_le_bytes)
            .map_err(|_| "cut short")? as usize;
        let end = p + 4 + n;
        if end > b.len() {
            return Err(format!("length {n} runs past the chunk's end"));
        }
        Ok((p + 4, end))
    };
    let (h0, h1) = take(at)?;
    let (d0, d1) = take(h1)?;
    Ok((&b[h0..h1], &b[d0..d1], d1))
}

/// A record header's fields.
struct Fields<'a>(Vec<(&'a str, &'a [u8])>);

impl<'a> Fields<'a> {
    fn parse(mut b: &'a [u8]) -> Result<Fields<'a>, String> {
        let mut out = Vec::new();
        while !b.is_empty() {
            let n = b
                .get(..4)
                .map(|l| u32::from_le_bytes([l[0], l[1], l[2], l[3]]) as usize)
                .ok_or("header field cut short")?;
            let f = b.get(4..4 + n).ok_or("header field runs past the header")?;
            let eq = f
                .iter()
                .position(|&c| c == b'=')
                .ok_or("header field without `=`")?;
            let name =
                std::str::from_utf8(&f[..eq]).map_err(|_| "header field name is not UTF-8")?;
            out.push((name, &f[eq + 1..]));
            b = &b[4 + n..];
        }
        Ok(Fields(out))
    }

    fn get(&self, name: &str) -> Option<&'a [u8]> {
        self.0.iter().find(|(n, _)| *n == name).map(|(_, v)| *v)
    }

    fn op(&self) -> Result<u8, String> {
        match self.get("op") {
            Some([op]) => Ok(*op),
            _ => Err("no one-byte `op` field".into()),
        }
    }

    fn u32(&self, name: &str) -> Option<u32> {
        self.get(name)?.try_into().ok().map(u32::from_le_bytes)
    }

    fn str(&self, name: &str) -> Option<&'a str> {
        std::str::from_utf8(self.get(name)?).ok()
    }
}

/// Connections and messages; `None` for every other kind.
fn interpret(fields: &Fields<'_>, data: &[u8]) -> Result<Option<Rec>, String> {
    match fields.op()? {
        OP_CONNECTION => {
            let id = fields.u32("conn").ok_or("connection without `conn`")?;
            let topic = fields
                .str("topic")
                .ok_or("connection without `topic`")?
                .to_string();
            // The type is in the connection header, which the data holds.
            let inner = Fields::parse(data).map_err(|e| format!("connection header: {e}"))?;
            let kind = inner.str("type").unwrap_or_default().to_string();
            Ok(Some(Rec::Connection { id, topic, kind }))
        }
        OP_MSG_DATA => {
            let conn = fields.u32("conn").ok_or("message without `conn`")?;
            let t = fields
                .get("time")
                .filter(|t| t.len() == 8)
                .ok_or("message without an 8-byte `time`")?;
            let sec = u32::from_le_bytes([t[0], t[1], t[2], t[3]]) as u64;
            let nsec = u32::from_le_bytes([t[4], t[5], t[6], t[7]]) as u64;
            Ok(Some(Rec::Message {
                conn,
                time_ns: sec * 1_000_000_000 + nsec,
                data: data.to_vec(),
            }))
        }
        _ => Ok(None),
    }
}

fn decompress(compression: &str, data: &[u8], size: u32) -> Result<Vec<u8>, String> {
    let mut out = Vec::with_capacity(size as usize);
    // One byte more than the header says: a chunk that decompresses to more is corrupt,
    // and no more than that is ever held.
    let limit = size as u64 + 1;
    let r = match compression {
        "none" => {
            return if data.len() == size as usize {
                Ok(data.to_vec())
            } else {
                Err(format!("{} bytes, the header says {size}", data.len()))
            };
        }
        "bz2" => bzip2::read::BzDecoder::new(data)
            .take(limit)
            .read_to_end(&mut out),
        "lz4" => lz4::Decoder::new(data).and_then(|d| d.take(limit).read_to_end(&mut out)),
        other => {
            return Err(format!(
                "compression `{other}` is not one of none, bz2, lz4"
            ));
        }
    };
    r.map_err(|e| format!("{compression}: {e}"))?;
    if out.len() != size as usize {
        return Err(format!(
            "{compression} data decompresses to {}{} bytes, the header says {size}",
            out.len().min(size as usize),
            if out.len() > size as usize { "+" } else { "" }
        ));
    }
    Ok(out)
}

// ---- message decoding (ROS 1 serialization: little-endian, no alignment) ----

struct Cur<'a> {
    b: &'a [u8],
    p: usize,
}

impl<'a> Cur<'a> {
    fn bytes(&mut self, n: usize) -> Result<&'a [u8], String> {
        let s = self
            .b
            .get(self.p..self.p.saturating_add(n))
            .ok_or_else(|| {
                format!(
                    "cut short at byte {} (needs {n} more of {})",
                    self.p,
                    self.b.len()
                )
            })?;
        self.p += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.bytes(1)?[0])
    }
    fn u32(&mut self) -> Result<u32, String> {
        let b = self.bytes(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn f64(&mut self) -> Result<f64, String> {
        let b = self.bytes(8)?;
        Ok(f64::from_le_bytes(b.try_into().map_err(|_| "f64")?))
    }
    fn string(&mut self) -> Result<String, String> {
        let n = self.u32()? as usize;
        Ok(String::from_utf8_lossy(self.bytes(n)?).into_owned())
    }
    /// `std_msgs/Header`: seq, stamp, frame_id.
    fn header(&mut self) -> Result<(u64, String), String> {
        let _seq = self.u32()?;
        let sec = self.u32()? as u64;
        let nsec = self.u32()? as u64;
        if nsec >= 1_000_000_000 {
            return Err(format!("header.stamp nanoseconds {nsec} are not below 1e9"));
        }
        Ok((sec * 1_000_000_000 + nsec, self.string()?))
    }
}

/// A ROS 1 `sensor_msgs/Image` as depth counts.
pub fn decode_image(topic: &str, time_ns: u64, data: &[u8]) -> Result<DepthFrame, String> {
    let mut c = Cur { b: data, p: 0 };
    let (stamp_ns, frame_id) = c.header()?;
    let height = c.u32()?;
    let width = c.u32()?;
    let encoding = c.string()?;
    let big = c.u8()? != 0;
    let step = c.u32()?;
    let n = c.u32()? as usize;
    let pixels = c.bytes(n)?;
    let (depth, unit) = image_depth(width, height, &encoding, big, step, pixels)?;
    Ok((
        ImageMsg {
            topic: topic.to_string(),
            stamp_ns,
            log_time_ns: time_ns,
            width,
            height,
            encoding,
            frame_id,
        },
        depth,
        unit,
    ))
}

/// The encoding of a ROS 1 `sensor_msgs/Image`.
fn image_encoding(data: &[u8]) -> Option<String> {
    let mut c = Cur { b: data, p: 0 };
    c.header().ok()?;
    c.u32().ok()?;
    c.u32().ok()?;
    c.string().ok()
}

/// The K of a ROS 1 `sensor_msgs/CameraInfo`.
pub fn decode_camera_info_k(data: &[u8]) -> Result<[f64; 9], String> {
    let mut c = Cur { b: data, p: 0 };
    c.header()?;
    c.u32()?; // height
    c.u32()?; // width
    c.string()?; // distortion_model
    let d = c.u32()? as usize;
    c.bytes(d.checked_mul(8).ok_or("D length overflows")?)?;
    let mut k = [0f64; 9];
    for v in &mut k {
        *v = c.f64()?;
    }
    Ok(k)
}

/// A ROS 1 bag's depth topic.
pub struct Ros1Bag {
    path: PathBuf,
    topic: String,
    conns: Vec<u32>,
    count: usize,
    camera_info: Option<Intrinsics>,
    /// Where the file stops being readable, found when it was opened.
    cut: Option<String>,
    stream: Option<Stream>,
    index: u64,
    done: bool,
}

impl Ros1Bag {
    /// Reads the bag through once: its connections, the depth topic (`topic`, or the first
    /// `sensor_msgs/Image` topic whose first image is `16UC1` or `32FC1`), the count and the
    /// `CameraInfo` beside it. A bag cut short is opened up to its last whole record (with a
    /// warning); one with no readable message at all is an error.
    pub fn open(path: &Path, topic: Option<&str>) -> Result<Ros1Bag, RosbagError> {
        let mut s = Stream::open(path)?;
        let mut conns: BTreeMap<u32, (String, String)> = BTreeMap::new();
        let mut counts: BTreeMap<u32, u64> = BTreeMap::new();
        let mut firsts: BTreeMap<u32, Vec<u8>> = BTreeMap::new();
        let mut cut = None;
        let mut records = 0u64;
        loop {
            match s.next() {
                Ok(None) => break,
                Ok(Some(Rec::Connection { id, topic, kind })) => {
                    conns.entry(id).or_insert((topic, kind));
                }
                Ok(Some(Rec::Message { conn, data, .. })) => {
                    records += 1;
                    *counts.entry(conn).or_insert(0) += 1;
                    let wanted = conns
                        .get(&conn)
                        .is_some_and(|(_, k)| k == IMAGE_TYPE || k == CAMERA_INFO_TYPE);
                    if wanted {
                        firsts.entry(conn).or_insert(data);
                    }
                }
                Err(e) => {
                    cut = Some(e);
                    break;
                }
            }
        }
        if let Some(e) = &cut {
            if records == 0 {
                return Err(RosbagError::file(path, e.clone()));
            }
            tracing::warn!(
                "{}: {e}; replaying the {records} messages before it",
                path.display()
            );
        }
        let mut by_topic: BTreeMap<String, (String, u64)> = BTreeMap::new();
        for (id, (t, k)) in &conns {
            let e = by_topic.entry(t.clone()).or_insert_with(|| (k.clone(), 0));
            e.1 += counts.get(id).copied().unwrap_or(0);
        }
        let topics: Vec<(String, String, u64)> =
            by_topic.into_iter().map(|(t, (k, n))| (t, k, n)).collect();
        let topic = match topic {
            Some(t) => {
                let Some((_, kind, _)) = topics.iter().find(|(n, _, _)| n == t) else {
                    return Err(RosbagError::file(
                        path,
                        format!("no topic {t}; topics: {}", listing(&topics)),
                    ));
                };
                if kind != IMAGE_TYPE {
                    return Err(RosbagError::file(
                        path,
                        format!("topic {t} carries {kind}, not {IMAGE_TYPE}"),
                    ));
                }
                t.to_string()
            }
            None => conns
                .iter()
                .find(|(id, (_, k))| {
                    k == IMAGE_TYPE
                        && firsts
                            .get(id)
                            .and_then(|d| image_encoding(d))
                            .is_some_and(|e| is_depth_encoding(&e))
                })
                .map(|(_, (t, _))| t.clone())
                .ok_or_else(|| {
                    RosbagError::file(
                        path,
                        format!(
                            "no {IMAGE_TYPE} topic with 16UC1 or 32FC1 depth; topics: {}",
                            listing(&topics)
                        ),
                    )
                })?,
        };
        let ids: Vec<u32> = conns
            .iter()
            .filter(|(_, (t, _))| *t == topic)
            .map(|(&id, _)| id)
            .collect();
        let count = ids
            .iter()
            .map(|id| counts.get(id).copied().unwrap_or(0) as usize)
            .sum();
        let ns = namespace(&topic);
        let mut cams: Vec<(&String, &u32)> = conns
            .iter()
            .filter(|(_, (t, k))| k == CAMERA_INFO_TYPE && namespace(t) == ns)
            .map(|(id, (t, _))| (t, id))
            .collect();
        cams.sort();
        let camera_info = cams.into_iter().find_map(|(_, id)| {
            let k = decode_camera_info_k(firsts.get(id)?).ok()?;
            intrinsics_from_k(&k)
        });
        Ok(Ros1Bag {
            path: path.to_path_buf(),
            topic,
            conns: ids,
            count,
            camera_info,
            cut,
            stream: None,
            index: 0,
            done: false,
        })
    }
}

impl DepthBag for Ros1Bag {
    fn next_depth(&mut self) -> Option<Result<DepthFrame, RosbagError>> {
        if self.done {
            return None;
        }
        if self.stream.is_none() {
            match Stream::open(&self.path) {
                Ok(s) => self.stream = Some(s),
                Err(e) => {
                    self.done = true;
                    return Some(Err(e));
                }
            }
        }
        let stream = self.stream.as_mut()?;
        loop {
            match stream.next() {
                Ok(None) => {
                    self.done = true;
                    return None;
                }
                Ok(Some(Rec::Message {
                    conn,
                    time_ns,
                    data,
                })) if self.conns.contains(&conn) => {
                    let index = self.index;
                    self.index += 1;
                    return Some(decode_image(&self.topic, time_ns, &data).map_err(|reason| {
                        RosbagError::Message {
                            path: self.path.clone(),
                            topic: self.topic.clone(),
                            index,
                            reason,
                        }
                    }));
                }
                Ok(Some(_)) => {}
                Err(e) => {
                    // The end found at open, or a file that changed since: said once.
                    self.done = true;
                    return Some(Err(RosbagError::file(&self.path, e)));
                }
            }
        }
    }

    fn rewind(&mut self) {
        self.stream = None;
        self.index = 0;
        self.done = false;
    }

    fn len(&self) -> usize {
        self.count
    }

    fn topic(&self) -> &str {
        &self.topic
    }

    fn camera_info(&self) -> Option<Intrinsics> {
        self.camera_info
    }

    fn describe(&self) -> String {
        format!(
            "ROS 1 bag, topic {} ({} images){}",
            self.topic,
            self.count,
            match &self.cut {
                Some(e) => format!(", cut short: {e}"),
                None => String::new(),
            }
        )
    }
}
