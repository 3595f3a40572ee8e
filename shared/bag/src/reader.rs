use crate::BagError;
use crate::msgs::{self, CameraInfo, Image};
use depthflow_contract::{Intrinsics, MAX_DIMENSION};
use mcap::records::{MessageHeader, Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};

/// One replayed depth image: its metadata, the counts (row-major, `width * height`) and the
/// metres per count.
pub type DepthFrame = (ImageMsg, Vec<u16>, f64);

/// Metadata of one replayed image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImageMsg {
    pub topic: String,
    /// `header.stamp` in ns.
    pub stamp_ns: u64,
    /// The MCAP message's log time in ns (when the recorder received it).
    pub log_time_ns: u64,
    pub width: u32,
    pub height: u32,
    pub encoding: String,
    pub frame_id: String,
}

/// Replays the depth images of one topic of a ROS 2 MCAP bag.
pub struct BagReader {
    /// The file, or `<memory>`: what errors name.
    path: PathBuf,
    origin: Origin,
    topic: String,
    channel_ids: Vec<u16>,
    topics: Vec<(String, String, u64)>,
    count: usize,
    camera_info: Option<Intrinsics>,
    stream: Stream,
    /// Messages of the topic consumed so far (the index named in errors).
    index: u64,
    /// Set after a file-level error: the stream cannot resynchronise.
    done: bool,
}

#[derive(Debug)]
struct ChannelInfo {
    topic: String,
    schema_name: String,
    message_encoding: String,
}

impl BagReader {
    /// Opens `path` and reads it through once to list its topics. `topic: None` picks the
    /// first (by channel id) `sensor_msgs/msg/Image` topic whose first message is `16UC1` or
    /// `32FC1`. A file that is truncated or otherwise unreadable fails here.
    pub fn open(path: &Path, topic: Option<&str>) -> Result<Self, BagError> {
        Self::open_origin(Origin::File(path.to_path_buf()), topic)
    }

    /// [`BagReader::open`] on a recording held in memory (errors name it `<memory>`).
    pub fn from_bytes(bytes: Vec<u8>, topic: Option<&str>) -> Result<Self, BagError> {
        Self::open_origin(Origin::Memory(bytes.into()), topic)
    }

    fn open_origin(origin: Origin, topic: Option<&str>) -> Result<Self, BagError> {
        let path = &origin.path();
        let mut stream = Stream::open(&origin)?;
        stream.check_framing()?;
        let mut schemas: BTreeMap<u16, String> = BTreeMap::new();
        let mut raw_channels: BTreeMap<u16, (String, u16, String)> = BTreeMap::new();
        let mut counts: BTreeMap<u16, u64> = BTreeMap::new();
        // First message of each Image and CameraInfo channel (decoded lazily below).
        let mut firsts: BTreeMap<u16, Vec<u8>> = BTreeMap::new();
        stream.pump(|rec| {
            match rec {
                Record::Schema { header, .. } => {
                    schemas.insert(header.id, header.name);
                }
                Record::Channel(c) => {
                    raw_channels.insert(c.id, (c.topic, c.schema_id, c.message_encoding));
                }
                Record::Message { header, data } => {
                    *counts.entry(header.channel_id).or_insert(0) += 1;
                    if let Some((_, sid, _)) = raw_channels.get(&header.channel_id) {
                        let wanted = schemas
                            .get(sid)
                            .is_some_and(|s| s == msgs::IMAGE_TYPE || s == msgs::CAMERA_INFO_TYPE);
                        if wanted && !firsts.contains_key(&header.channel_id) {
                            firsts.insert(header.channel_id, data.into_owned());
                        }
                    }
                }
                _ => {}
            }
            Ok(None::<()>)
        })?;

        let channels: BTreeMap<u16, ChannelInfo> = raw_channels
            .into_iter()
            .map(|(id, (topic, sid, message_encoding))| {
                let schema_name = schemas.get(&sid).cloned().unwrap_or_default();
                let info = ChannelInfo {
                    topic,
                    schema_name,
                    message_encoding,
                };
                (id, info)
            })
            .collect();
        let is_image =
            |c: &ChannelInfo| c.schema_name == msgs::IMAGE_TYPE && c.message_encoding == "cdr";

        let mut by_topic: BTreeMap<String, (String, u64)> = BTreeMap::new();
        for (id, c) in &channels {
            let e = by_topic
                .entry(c.topic.clone())
                .or_insert_with(|| (c.schema_name.clone(), 0));
            e.1 += counts.get(id).copied().unwrap_or(0);
        }
        let topics: Vec<(String, String, u64)> =
            by_topic.into_iter().map(|(t, (s, n))| (t, s, n)).collect();
        let listing = || {
            topics
                .iter()
                .map(|(t, s, n)| format!("{t} [{s}, {n}]"))
                .collect::<Vec<_>>()
                .join(", ")
        };

        let topic = match topic {
            Some(t) => {
                let c =
                    channels
                        .values()
                        .find(|c| c.topic == t)
                        .ok_or_else(|| BagError::Topic {
                            path: path.to_path_buf(),
                            reason: format!("no topic {t}; topics: {}", listing()),
                        })?;
                if !is_image(c) {
                    return Err(BagError::Topic {
                        path: path.to_path_buf(),
                        reason: format!(
                            "topic {t} carries {} ({}), not CDR sensor_msgs/msg/Image",
                            c.schema_name, c.message_encoding
                        ),
                    });
                }
                t.to_string()
            }
            None => {
                let depth = channels.iter().find(|(id, c)| {
                    is_image(c)
                        && firsts
                            .get(id)
                            .and_then(|b| msgs::decode::<Image>(b).ok())
                            .is_some_and(|m| m.encoding == "16UC1" || m.encoding == "32FC1")
                });
                match depth {
                    Some((_, c)) => c.topic.clone(),
                    None => {
                        return Err(BagError::Topic {
                            path: path.to_path_buf(),
                            reason: format!(
                                "no sensor_msgs/msg/Image topic with 16UC1 or 32FC1 depth; topics: {}",
                                listing()
                            ),
                        });
                    }
                }
            }
        };
        let channel_ids: Vec<u16> = channels
            .iter()
            .filter(|(_, c)| c.topic == topic)
            .map(|(&id, _)| id)
            .collect();
        let count = channel_ids
            .iter()
            .map(|id| counts.get(id).copied().unwrap_or(0) as usize)
            .sum();

        // CameraInfo in the same namespace: `/cam/depth/image_raw` pairs with
        // `/cam/depth/camera_info`. The first (by topic name) with usable K wins.
        let ns = namespace(&topic);
        let mut cams: Vec<(&str, &Vec<u8>)> = channels
            .iter()
            .filter(|(_, c)| {
                c.schema_name == msgs::CAMERA_INFO_TYPE
                    && c.message_encoding == "cdr"
                    && namespace(&c.topic) == ns
            })
            .filter_map(|(id, c)| firsts.get(id).map(|b| (c.topic.as_str(), b)))
            .collect();
        cams.sort_by(|a, b| a.0.cmp(b.0));
        let camera_info = cams
            .into_iter()
            .find_map(|(_, b)| intrinsics_from_k(&msgs::decode::<CameraInfo>(b).ok()?.k));

        Ok(Self {
            path: path.to_path_buf(),
            stream: Stream::open(&origin)?,
            origin,
            topic,
            channel_ids,
            topics,
            count,
            camera_info,
            index: 0,
            done: false,
        })
    }

    /// `(topic, schema name, message count)` for every topic, sorted by topic.
    pub fn topics(&self) -> Vec<(String, String, u64)> {
        self.topics.clone()
    }

    /// The topic being replayed.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// The next image of the topic (file order) as depth counts with their unit in metres:
    /// `16UC1`/`mono16` as-is with unit 0.001; `32FC1` metres to millimetres (NaN, inf, ≤ 0 and
    /// > 65.535 m become 0). `None` at the end of the file.
    pub fn next_depth(&mut self) -> Option<Result<DepthFrame, BagError>> {
        if self.done {
            return None;
        }
        let ids = &self.channel_ids;
        let next = self.stream.pump(|rec| match rec {
            Record::Message { header, data } if ids.contains(&header.channel_id) => {
                Ok(Some((header, data.into_owned())))
            }
            _ => Ok(None),
        });
        let (header, data) = match next {
            Ok(Some(m)) => m,
            Ok(None) => {
                self.done = true;
                return None;
            }
            Err(e) => {
                self.done = true;
                return Some(Err(e));
            }
        };
        let index = self.index;
        self.index += 1;
        Some(
            decode_depth(&self.topic, &header, &data).map_err(|reason| BagError::Message {
                path: self.path.clone(),
                topic: self.topic.clone(),
                index,
                reason,
            }),
        )
    }

    /// Back to the first message of the topic.
    pub fn rewind(&mut self) {
        match Stream::open(&self.origin) {
            Ok(s) => {
                self.stream = s;
                self.index = 0;
                self.done = false;
            }
            // The file vanished since `open`: nothing more to replay.
            Err(_) => self.done = true,
        }
    }

    /// Messages on the topic.
    pub fn len(&self) -> usize {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Intrinsics from the first message of a `sensor_msgs/msg/CameraInfo` topic in the same
    /// namespace as the image topic, if there is one with a usable K.
    pub fn camera_info(&self) -> Option<Intrinsics> {
        self.camera_info
    }
}

/// The intrinsics in a `CameraInfo`'s row-major K, if usable (an uncalibrated camera
/// publishes K = 0).
pub fn intrinsics_from_k(k: &[f64; 9]) -> Option<Intrinsics> {
    let k = Intrinsics {
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
    };
    let usable = k.fx.is_finite() && k.fy.is_finite() && k.fx > 0.0 && k.fy > 0.0;
    (usable && k.cx.is_finite() && k.cy.is_finite()).then_some(k)
}

/// `/cam/depth/image_raw` -> `/cam/depth`: a CameraInfo pairs with the images of its
/// namespace.
pub fn namespace(topic: &str) -> &str {
    topic.rsplit_once('/').map_or("", |(ns, _)| ns)
}

/// Decodes one `sensor_msgs/msg/Image` into depth counts; every length is checked first.
fn decode_depth(topic: &str, header: &MessageHeader, data: &[u8]) -> Result<DepthFrame, String> {
    decode_image_depth(topic, header.log_time, data)
}

/// One CDR `sensor_msgs/msg/Image` (as MCAP and sqlite3 bags store it) into depth counts;
/// `log_time_ns` is when the recorder received it.
pub fn decode_image_depth(
    topic: &str,
    log_time_ns: u64,
    data: &[u8],
) -> Result<DepthFrame, String> {
    let img: Image = msgs::decode(data)?;
    let stamp_ns = img
        .header
        .stamp
        .to_ns()
        .map_err(|e| format!("header.{e}"))?;
    let (out, unit) = image_depth(
        img.width,
        img.height,
        &img.encoding,
        img.is_bigendian != 0,
        img.step,
        &img.data,
    )?;
    let meta = ImageMsg {
        topic: topic.to_string(),
        stamp_ns,
        log_time_ns,
        width: img.width,
        height: img.height,
        encoding: img.encoding,
        frame_id: img.header.frame_id,
    };
    Ok((meta, out, unit))
}

/// The pixels of a `sensor_msgs/Image` (ROS 1 or 2, the fields are the same) as depth counts
/// with their unit in metres: `16UC1`/`mono16` as-is with unit 0.001; `32FC1` metres to
/// millimetres (NaN, inf, <= 0 and > 65.535 m become 0). Size, step and data length are
/// checked before anything is read.
pub fn image_depth(
    w: u32,
    h: u32,
    encoding: &str,
    big: bool,
    step: u32,
    data: &[u8],
) -> Result<(Vec<u16>, f64), String> {
    if w == 0 || h == 0 || w > MAX_DIMENSION || h > MAX_DIMENSION {
        return Err(format!(
            "image size {w}x{h} is out of range (1..={MAX_DIMENSION})"
        ));
    }
    let bpp: usize = match encoding {
        "16UC1" | "mono16" => 2,
        "32FC1" => 4,
        other => {
            return Err(format!(
                "encoding `{other}` is not a depth encoding (16UC1, mono16, 32FC1)"
            ));
        }
    };
    let row = w as usize * bpp;
    let step = step as usize;
    if step < row {
        return Err(format!(
            "step {step} is shorter than a row ({w} x {bpp} bytes)"
        ));
    }
    let expected = step * h as usize;
    if data.len() != expected {
        return Err(format!(
            "data has {} bytes, step {step} x height {h} = {expected}",
            data.len()
        ));
    }
    let mut out = Vec::with_capacity(w as usize * h as usize);
    for r in data.chunks_exact(step) {
        let pixels = r.get(..row).unwrap_or_default();
        if bpp == 2 {
            out.extend(pixels.chunks_exact(2).map(|b| {
                let b = [b[0], b[1]];
                if big {
                    u16::from_be_bytes(b)
                } else {
                    u16::from_le_bytes(b)
                }
            }));
        } else {
            out.extend(pixels.chunks_exact(4).map(|b| {
                let b = [b[0], b[1], b[2], b[3]];
                let m = if big {
                    f32::from_be_bytes(b)
                } else {
                    f32::from_le_bytes(b)
                };
                msgs::metres_to_mm(m)
            }));
        }
    }
    Ok((out, 0.001))
}

/// Where a recording's bytes are: a file (opened again to rewind) or memory.
#[derive(Clone)]
enum Origin {
    File(PathBuf),
    Memory(std::sync::Arc<[u8]>),
}

impl Origin {
    fn path(&self) -> PathBuf {
        match self {
            Origin::File(p) => p.clone(),
            Origin::Memory(_) => PathBuf::from("<memory>"),
        }
    }
}

/// The bytes of an [`Origin`] as one readable stream.
enum Input {
    File(File),
    Memory(std::io::Cursor<std::sync::Arc<[u8]>>),
}

impl Read for Input {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        match self {
            Input::File(f) => f.read(buf),
            Input::Memory(c) => c.read(buf),
        }
    }
}

impl std::io::Seek for Input {
    fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
        match self {
            Input::File(f) => f.seek(pos),
            Input::Memory(c) => c.seek(pos),
        }
    }
}

/// A linear, streaming pass over an MCAP file (chunks decompressed one at a time).
struct Stream {
    path: PathBuf,
    file: Input,
    reader: LinearReader,
}

/// Largest record we accept (a corrupt length must not allocate GBs): room for an
/// 8192 x 8192 `32FC1` image, the largest the graph takes, plus its header.
const RECORD_LIMIT: usize = 8192 * 8192 * 4 + (1 << 20);
/// Most bytes handed to the reader per read: the reader's request comes from lengths in the
/// file, so a corrupt length would otherwise size one huge buffer before EOF is noticed.
const READ_CAP: usize = 8 << 20;

impl Stream {
    fn open(origin: &Origin) -> Result<Self, BagError> {
        let path = origin.path();
        let file = match origin {
            Origin::File(p) => Input::File(File::open(p).map_err(|source| BagError::Io {
                path: path.clone(),
                source,
            })?),
            Origin::Memory(b) => Input::Memory(std::io::Cursor::new(b.clone())),
        };
        let options = LinearReaderOptions::default()
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(RECORD_LIMIT);
        Ok(Self {
            path,
            file,
            reader: LinearReader::new_with_options(options),
        })
    }

    /// Rejects what the `mcap` crate would misread (see [`crate::chunks`]); the stream is
    /// back at its start after it.
    fn check_framing(&mut self) -> Result<(), BagError> {
        use std::io::Seek;
        let checked = crate::chunks::check_uncompressed_chunks(&mut self.file);
        self.file
            .seek(std::io::SeekFrom::Start(0))
            .map_err(|source| BagError::Io {
                path: self.path.clone(),
                source,
            })?;
        checked.map_err(|reason| BagError::Mcap {
            path: self.path.clone(),
            reason,
        })
    }

    /// Feeds records to `visit` until it returns `Some`, or the file ends (`None`).
    fn pump<T>(
        &mut self,
        mut visit: impl FnMut(Record<'_>) -> Result<Option<T>, BagError>,
    ) -> Result<Option<T>, BagError> {
        loop {
            let event = match self.reader.next_event() {
                None => return Ok(None),
                Some(Ok(e)) => e,
                Some(Err(mcap::McapError::UnexpectedEof)) => {
                    return Err(BagError::Mcap {
                        path: self.path.clone(),
                        reason: "file ends inside a record (truncated recording?)".into(),
                    });
                }
                Some(Err(e)) => {
                    return Err(BagError::Mcap {
                        path: self.path.clone(),
                        reason: e.to_string(),
                    });
                }
            };
            match event {
                LinearReadEvent::ReadRequest(need) => {
                    let buf = self.reader.insert(need.clamp(4096, READ_CAP));
                    let n = loop {
                        match self.file.read(buf) {
                            Ok(n) => break n,
                            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                            Err(source) => {
                                return Err(BagError::Io {
                                    path: self.path.clone(),
                                    source,
                                });
                            }
                        }
                    };
                    self.reader.notify_read(n);
                }
                LinearReadEvent::Record { data, opcode } => {
                    // Summary-section copies of schemas/channels and index records are
                    // harmless; only parse what we use.
                    if !matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE) {
                        continue;
                    }
                    let rec = mcap::parse_record(opcode, data).map_err(|e| BagError::Mcap {
                        path: self.path.clone(),
                        reason: format!("bad record (opcode {opcode:#04x}): {e}"),
                    })?;
                    if let Some(t) = visit(rec)? {
                        return Ok(Some(t));
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::msgs::metres_to_mm;

    #[test]
    fn metres_convert_with_invalid_as_zero() {
        assert_eq!(metres_to_mm(1.2345), 1235);
        assert_eq!(metres_to_mm(f32::NAN), 0);
        assert_eq!(metres_to_mm(f32::INFINITY), 0);
        assert_eq!(metres_to_mm(-1.0), 0);
        assert_eq!(metres_to_mm(0.0), 0);
        assert_eq!(metres_to_mm(65.535), 65_535);
        assert_eq!(metres_to_mm(65.6), 0);
    }

    #[test]
    fn namespaces() {
        assert_eq!(namespace("/cam/depth/image_raw"), "/cam/depth");
        assert_eq!(namespace("/image"), "");
        assert_eq!(namespace("image"), "");
    }
}
