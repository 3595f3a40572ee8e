//! ROS 2 bags (rosbag2): a directory with `metadata.yaml` and the storage files it lists in
//! `relative_file_paths` (a split bag has several, replayed in that order), each an MCAP file
//! (`storage_identifier: mcap`, read by [`depthflow_bag::BagReader`]) or an SQLite database
//! (`sqlite3`, `.db3`: tables `topics` and `messages`, CDR messages, replayed by `timestamp`
//! as `ros2 bag play` does; needs the cargo feature `sqlite`). Compressed bags
//! (`compression_format: zstd`) are refused with the command that decompresses them.

use crate::yaml::{self, Node};
use crate::{DepthBag, RosbagError};
use depthflow_bag::{BagReader, DepthFrame};
use depthflow_contract::Intrinsics;
use std::path::{Path, PathBuf};

/// How a ROS 2 bag stores its messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Storage {
    Mcap,
    Sqlite,
}

pub const IMAGE_TYPE: &str = "sensor_msgs/msg/Image";
pub const CAMERA_INFO_TYPE: &str = "sensor_msgs/msg/CameraInfo";

/// The parts of `metadata.yaml` the replay needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Metadata {
    pub storage: Storage,
    /// The storage files, in order, as the directory's paths.
    pub files: Vec<PathBuf>,
}

impl Metadata {
    pub fn read(dir: &Path) -> Result<Metadata, RosbagError> {
        let path = dir.join("metadata.yaml");
        let text = std::fs::read_to_string(&path).map_err(|e| {
            RosbagError::file(
                dir,
                format!("no readable metadata.yaml, so not a ROS 2 bag directory ({e})"),
            )
        })?;
        let bad = |reason: String| RosbagError::file(&path, reason);
        let root = yaml::parse(&text).map_err(|e| bad(format!("not YAML: {e}")))?;
        let info = root
            .get("rosbag2_bagfile_information")
            .ok_or_else(|| bad("no `rosbag2_bagfile_information`".into()))?;
        let field = |k: &str| info.get(k).and_then(Node::str).unwrap_or_default();
        let storage = match field("storage_identifier") {
            "mcap" => Storage::Mcap,
            "sqlite3" => Storage::Sqlite,
            other => {
                return Err(bad(format!(
                    "storage_identifier `{other}` is not one of mcap, sqlite3"
                )));
            }
        };
        let (format, mode) = (field("compression_format"), field("compression_mode"));
        if !format.is_empty() || !(mode.is_empty() || mode.eq_ignore_ascii_case("none")) {
            return Err(bad(format!(
                "the bag is compressed ({format}, {mode}), which is not read here: \
                 `ros2 bag decompress` (or `rosbags-convert`) writes an uncompressed copy"
            )));
        }
        let files: Vec<PathBuf> = info
            .get("relative_file_paths")
            .map(Node::seq)
            .unwrap_or_default()
            .iter()
            .filter_map(Node::str)
            .map(|f| dir.join(f))
            .collect();
        if files.is_empty() {
            return Err(bad("no relative_file_paths".into()));
        }
        for f in &files {
            if !f.is_file() {
                return Err(bad(format!(
                    "lists {}, which is not there",
                    f.file_name().unwrap_or_default().to_string_lossy()
                )));
            }
        }
        Ok(Metadata { storage, files })
    }
}

/// One storage file being replayed.
enum Cursor {
    /// The index of its reader in `Ros2Bag::mcap`.
    Mcap(usize),
    #[cfg(feature = "sqlite")]
    Sqlite(sqlite::Replay),
}

/// A ROS 2 bag's depth topic.
pub struct Ros2Bag {
    what: PathBuf,
    storage: Storage,
    files: Vec<PathBuf>,
    topic: String,
    count: usize,
    camera_info: Option<Intrinsics>,
    /// MCAP storage: each file's reader, from the scan (`None`: the file lacks the topic).
    mcap: Vec<Option<BagReader>>,
    /// The file being read, and its cursor (files without the topic are passed by).
    file: usize,
    cursor: Option<Cursor>,
    index: u64,
}

impl Ros2Bag {
    /// A bag directory, by its `metadata.yaml`.
    pub fn open_dir(dir: &Path, topic: Option<&str>) -> Result<Ros2Bag, RosbagError> {
        let m = Metadata::read(dir)?;
        Ros2Bag::open_files(dir, m.storage, m.files, topic)
    }

    /// Storage files of one bag (`what` names the bag in messages), in replay order.
    pub fn open_files(
        what: &Path,
        storage: Storage,
        files: Vec<PathBuf>,
        topic: Option<&str>,
    ) -> Result<Ros2Bag, RosbagError> {
        let mut mcap = Vec::new();
        let (topic, count, camera_info) = match storage {
            Storage::Mcap => scan_mcap(&files, topic, &mut mcap)?,
            Storage::Sqlite => scan_sqlite(what, &files, topic)?,
        };
        Ok(Ros2Bag {
            what: what.to_path_buf(),
            storage,
            files,
            topic,
            count,
            camera_info,
            mcap,
            file: 0,
            cursor: None,
            index: 0,
        })
    }

    /// The cursor of file `i` on the topic, `Ok(None)` if the file has none of it.
    fn open_cursor(&self, i: usize) -> Result<Option<Cursor>, RosbagError> {
        match self.storage {
            Storage::Mcap => Ok(self
                .mcap
                .get(i)
                .and_then(Option::as_ref)
                .map(|_| Cursor::Mcap(i))),
            #[cfg(feature = "sqlite")]
            Storage::Sqlite => {
                sqlite::Replay::open(&self.files[i], &self.topic).map(|r| r.map(Cursor::Sqlite))
            }
            #[cfg(not(feature = "sqlite"))]
            Storage::Sqlite => Err(no_sqlite(&self.files[i])),
        }
    }
}

impl DepthBag for Ros2Bag {
    fn next_depth(&mut self) -> Option<Result<DepthFrame, RosbagError>> {
        loop {
            if self.cursor.is_none() {
                if self.file >= self.files.len() {
                    return None;
                }
                let i = self.file;
                self.file += 1;
                match self.open_cursor(i) {
                    Ok(c) => self.cursor = c,
                    // A split file that cannot be read: said, and the next one follows.
                    Err(e) => return Some(Err(e)),
                }
                continue;
            }
            let next = match self.cursor.as_mut()? {
                Cursor::Mcap(i) => self.mcap[*i]
                    .as_mut()
                    .and_then(|r| r.next_depth())
                    .map(|r| r.map_err(RosbagError::from)),
                #[cfg(feature = "sqlite")]
                Cursor::Sqlite(r) => r.next_depth(&self.topic, self.index),
            };
            match next {
                None => self.cursor = None,
                Some(r) => {
                    self.index += 1;
                    return Some(r);
                }
            }
        }
    }

    fn rewind(&mut self) {
        self.file = 0;
        self.cursor = None;
        self.index = 0;
        for r in self.mcap.iter_mut().flatten() {
            r.rewind();
        }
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
            "ROS 2 bag {} ({}, {} file{}), topic {} ({} images)",
            self.what.display(),
            match self.storage {
                Storage::Mcap => "mcap",
                Storage::Sqlite => "sqlite3",
            },
            self.files.len(),
            if self.files.len() == 1 { "" } else { "s" },
            self.topic,
            self.count
        )
    }
}

/// The topic, its count over all files, and its camera's intrinsics; each file's reader
/// (or `None` where a split lacks the topic) into `readers`.
fn scan_mcap(
    files: &[PathBuf],
    topic: Option<&str>,
    readers: &mut Vec<Option<BagReader>>,
) -> Result<(String, usize, Option<Intrinsics>), RosbagError> {
    let mut chosen: Option<String> = topic.map(str::to_string);
    let (mut count, mut cam, mut first_err) = (0usize, None, None);
    for (i, f) in files.iter().enumerate() {
        match BagReader::open(f, chosen.as_deref()) {
            Ok(r) => {
                if chosen.is_none() {
                    // The topic is chosen here: earlier splits get their readers for it.
                    chosen = Some(r.topic().to_string());
                    for (j, g) in files[..i].iter().enumerate() {
                        readers[j] = BagReader::open(g, chosen.as_deref()).ok();
                        count += readers[j].as_ref().map_or(0, BagReader::len);
                    }
                }
                count += r.len();
                cam = cam.or(r.camera_info());
                readers.push(Some(r));
            }
            // This split has no such topic (or no depth topic yet): the others may.
            Err(e @ depthflow_bag::BagError::Topic { .. }) => {
                first_err.get_or_insert(e);
                readers.push(None);
            }
            Err(e) => return Err(e.into()),
        }
    }
    match chosen {
        Some(t) if readers.iter().any(Option::is_some) => Ok((t, count, cam)),
        _ => Err(first_err
            .map(RosbagError::from)
            .unwrap_or_else(|| RosbagError::file(&files[0], "no files"))),
    }
}

#[cfg(not(feature = "sqlite"))]
fn no_sqlite(path: &Path) -> RosbagError {
    RosbagError::file(
        path,
        "a ROS 2 bag in sqlite3 storage: this build reads them only with the cargo feature \
         `rosbag-sqlite` (needs Debian's libsqlite3-dev; deploy/install-deps.sh installs it), \
         or convert it to MCAP (`ros2 bag convert`)",
    )
}

#[cfg(not(feature = "sqlite"))]
fn scan_sqlite(
    what: &Path,
    _files: &[PathBuf],
    _topic: Option<&str>,
) -> Result<(String, usize, Option<Intrinsics>), RosbagError> {
    Err(no_sqlite(what))
}

#[cfg(feature = "sqlite")]
fn scan_sqlite(
    _what: &Path,
    files: &[PathBuf],
    topic: Option<&str>,
) -> Result<(String, usize, Option<Intrinsics>), RosbagError> {
    sqlite::scan(files, topic)
}

#[cfg(feature = "sqlite")]
mod sqlite {
    use super::{CAMERA_INFO_TYPE, IMAGE_TYPE};
    use crate::{RosbagError, is_depth_encoding, listing};
    use depthflow_bag::{CameraInfo, DepthFrame, Image, decode_cdr, intrinsics_from_k, namespace};
    use depthflow_contract::Intrinsics;
    use rusqlite::{Connection, OpenFlags, OptionalExtension};
    use std::path::{Path, PathBuf};

    struct Db {
        path: PathBuf,
        conn: Connection,
    }

    struct Topic {
        id: i64,
        name: String,
        kind: String,
        format: String,
        count: u64,
    }

    impl Db {
        fn open(path: &Path) -> Result<Db, RosbagError> {
            let conn = Connection::open_with_flags(
                path,
                OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
            )
            .map_err(|e| RosbagError::file(path, format!("sqlite3: {e}")))?;
            Ok(Db {
                path: path.to_path_buf(),
                conn,
            })
        }

        fn err(&self, e: rusqlite::Error) -> RosbagError {
            RosbagError::file(&self.path, format!("sqlite3: {e}"))
        }

        fn topics(&self) -> Result<Vec<Topic>, RosbagError> {
            let mut counts = std::collections::BTreeMap::new();
            let mut q = self
                .conn
                .prepare("SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id")
                .map_err(|e| self.err(e))?;
            let rows = q
                .query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, i64>(1)?)))
                .map_err(|e| self.err(e))?;
            for r in rows {
                let (id, n) = r.map_err(|e| self.err(e))?;
                counts.insert(id, n.max(0) as u64);
            }
            let mut q = self
                .conn
                .prepare("SELECT id, name, type, serialization_format FROM topics ORDER BY id")
                .map_err(|e| self.err(e))?;
            let rows = q
                .query_map([], |r| {
                    Ok(Topic {
                        id: r.get(0)?,
                        name: r.get(1)?,
                        kind: r.get(2)?,
                        format: r.get(3)?,
                        count: 0,
                    })
                })
                .map_err(|e| self.err(e))?;
            let mut out = vec![];
            for r in rows {
                let mut t = r.map_err(|e| self.err(e))?;
                t.count = counts.get(&t.id).copied().unwrap_or(0);
                out.push(t);
            }
            Ok(out)
        }

        /// The topic's first message (by time, as it is replayed).
        fn first(&self, topic: i64) -> Result<Option<Vec<u8>>, RosbagError> {
            self.conn
                .query_row(
                    "SELECT data FROM messages WHERE topic_id = ?1 ORDER BY timestamp, id LIMIT 1",
                    [topic],
                    |r| r.get(0),
                )
                .optional()
                .map_err(|e| self.err(e))
        }
    }

    /// The topic, its count over all files, and its camera's intrinsics.
    pub fn scan(
        files: &[PathBuf],
        topic: Option<&str>,
    ) -> Result<(String, usize, Option<Intrinsics>), RosbagError> {
        let mut chosen: Option<String> = topic.map(str::to_string);
        let mut count = 0usize;
        let mut cam = None;
        let mut all: Vec<(String, String, u64)> = vec![];
        for f in files {
            let db = Db::open(f)?;
            let topics = db.topics()?;
            for t in &topics {
                match all.iter_mut().find(|(n, _, _)| *n == t.name) {
                    Some(e) => e.2 += t.count,
                    None => all.push((t.name.clone(), t.kind.clone(), t.count)),
                }
            }
            if chosen.is_none() {
                for t in topics
                    .iter()
                    .filter(|t| t.kind == IMAGE_TYPE && t.format == "cdr")
                {
                    let enc = db
                        .first(t.id)?
                        .and_then(|d| decode_cdr::<Image>(&d).ok())
                        .map(|i| i.encoding);
                    if enc.is_some_and(|e| is_depth_encoding(&e)) {
                        chosen = Some(t.name.clone());
                        break;
                    }
                }
            }
            let Some(name) = &chosen else { continue };
            let Some(t) = topics.iter().find(|t| &t.name == name) else {
                continue;
            };
            if t.kind != IMAGE_TYPE || t.format != "cdr" {
                return Err(RosbagError::file(
                    f,
                    format!(
                        "topic {name} carries {} ({}), not CDR {IMAGE_TYPE}",
                        t.kind, t.format
                    ),
                ));
            }
            count += t.count as usize;
            if cam.is_none() {
                let ns = namespace(name);
                for c in topics.iter().filter(|c| {
                    c.kind == CAMERA_INFO_TYPE && c.format == "cdr" && namespace(&c.name) == ns
                }) {
                    cam = db
                        .first(c.id)?
                        .and_then(|d| decode_cdr::<CameraInfo>(&d).ok())
                        .and_then(|ci| intrinsics_from_k(&ci.k));
                    if cam.is_some() {
                        break;
                    }
                }
            }
        }
        all.sort();
        match chosen {
            Some(t) if all.iter().any(|(n, _, _)| *n == t) => Ok((t, count, cam)),
            Some(t) => Err(RosbagError::file(
                &files[0],
                format!("no topic {t}; topics: {}", listing(&all)),
            )),
            None => Err(RosbagError::file(
                &files[0],
                format!(
                    "no {IMAGE_TYPE} topic with 16UC1 or 32FC1 depth; topics: {}",
                    listing(&all)
                ),
            )),
        }
    }

    /// One database's messages on the topic, in time order.
    pub struct Replay {
        db: Db,
        /// Row ids by (timestamp, id); each message is read when it is due.
        ids: Vec<i64>,
        pos: usize,
    }

    impl Replay {
        pub fn open(path: &Path, topic: &str) -> Result<Option<Replay>, RosbagError> {
            let db = Db::open(path)?;
            let id: Option<i64> = db
                .conn
                .query_row("SELECT id FROM topics WHERE name = ?1", [topic], |r| {
                    r.get(0)
                })
                .optional()
                .map_err(|e| db.err(e))?;
            let Some(id) = id else { return Ok(None) };
            let ids = {
                let mut q = db
                    .conn
                    .prepare("SELECT id FROM messages WHERE topic_id = ?1 ORDER BY timestamp, id")
                    .map_err(|e| db.err(e))?;
                let rows = q
                    .query_map([id], |r| r.get::<_, i64>(0))
                    .map_err(|e| db.err(e))?;
                rows.collect::<Result<Vec<_>, _>>().map_err(|e| db.err(e))?
            };
            Ok(Some(Replay { db, ids, pos: 0 }))
        }

        pub fn next_depth(
            &mut self,
            topic: &str,
            index: u64,
        ) -> Option<Result<DepthFrame, RosbagError>> {
            let id = *self.ids.get(self.pos)?;
            self.pos += 1;
            let msg_err = |reason: String| RosbagError::Message {
                path: self.db.path.clone(),
                topic: topic.to_string(),
                index,
                reason,
            };
            let row: Result<(i64, Vec<u8>), _> = self.db.conn.query_row(
                "SELECT timestamp, data FROM messages WHERE id = ?1",
                [id],
                |r| Ok((r.get(0)?, r.get(1)?)),
            );
            Some(match row {
                Err(e) => Err(msg_err(format!("sqlite3: {e}"))),
                Ok((t, data)) => depthflow_bag::decode_image_depth(topic, t.max(0) as u64, &data)
                    .map_err(msg_err),
            })
        }
    }
}
