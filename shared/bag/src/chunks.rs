//! A check of the uncompressed chunks' record framing before the `mcap` crate reads them.
//!
//! `mcap` 0.26 (the newest release) subtracts each record's length inside an uncompressed
//! chunk from the chunk's remaining bytes without checking it fits: a record that runs past
//! its chunk's declared length panics in a build with overflow checks and, without them,
//! wraps and reads the rest of the file as if it were inside the chunk. Fuzzing found it
//! (`docs/fuzzing.md`). This walks the file's records (their 9-byte opcode/length heads only,
//! seeking over the bodies) and rejects such a chunk with its offset, so every build gives
//! the same clear error. Anything else that is wrong (truncation, bad lengths outside
//! chunks) is left to the reader, which reports it.

use std::io::{Read, Seek, SeekFrom};

const MAGIC_LEN: u64 = 8;
const OP_CHUNK: u8 = 0x06;
const OP_FOOTER: u8 = 0x02;
/// Opcode and length.
const HEAD: u64 = 9;
/// Start time, end time, uncompressed size, uncompressed CRC.
const CHUNK_FIXED: u64 = 8 + 8 + 8 + 4;

/// `Err(reason)` when an uncompressed chunk's records do not tile its records section.
pub(crate) fn check_uncompressed_chunks<R: Read + Seek>(r: &mut R) -> Result<(), String> {
    let end = match r.seek(SeekFrom::End(0)) {
        Ok(n) => n,
        Err(_) => return Ok(()),
    };
    let mut pos = MAGIC_LEN;
    while pos + HEAD <= end {
        let Some((opcode, len)) = read_head(r, pos) else {
            return Ok(());
        };
        let body = pos + HEAD;
        let next = body.saturating_add(len);
        if opcode == OP_FOOTER {
            return Ok(());
        }
        if opcode == OP_CHUNK {
            // Also when the file ends inside the chunk: the reader goes through the records
            // it has before it notices the end.
            check_chunk(r, pos, body, next)?;
        }
        if next > end {
            return Ok(());
        }
        pos = next;
    }
    Ok(())
}

/// One chunk whose body spans `body..next` (as declared: the file may end before).
fn check_chunk<R: Read + Seek>(r: &mut R, at: u64, body: u64, next: u64) -> Result<(), String> {
    let Some(clen) = read_u32(r, body + CHUNK_FIXED) else {
        return Ok(());
    };
    let records_len_at = body + CHUNK_FIXED + 4 + clen as u64;
    if clen != 0 || records_len_at + 8 > next {
        // Compressed (the decompressor bounds its records) or too short: the reader reports it.
        return Ok(());
    }
    let Some(records_len) = read_u64(r, records_len_at) else {
        return Ok(());
    };
    let start = records_len_at + 8;
    if records_len > next - start {
        return Ok(());
    }
    let mut p = start;
    let stop = start + records_len;
    while p < stop {
        let bad = |what: &str| {
            Err(format!(
                "the uncompressed chunk at byte {at}: {what} at byte {p} runs past the chunk's \
                 records ({records_len} bytes from byte {start})"
            ))
        };
        if stop - p < HEAD {
            return bad("a record head");
        }
        let Some((_, len)) = read_head(r, p) else {
            // The file ends first: the reader reports that.
            return Ok(());
        };
        if len > stop - p - HEAD {
            return bad("a record");
        }
        p += HEAD + len;
    }
    Ok(())
}

fn read_at<const N: usize, R: Read + Seek>(r: &mut R, pos: u64) -> Option<[u8; N]> {
    r.seek(SeekFrom::Start(pos)).ok()?;
    let mut b = [0u8; N];
    r.read_exact(&mut b).ok()?;
    Some(b)
}

fn read_head<R: Read + Seek>(r: &mut R, pos: u64) -> Option<(u8, u64)> {
    let b: [u8; 9] = read_at(r, pos)?;
    Some((b[0], u64::from_le_bytes(b[1..].try_into().ok()?)))
}

fn read_u32<R: Read + Seek>(r: &mut R, pos: u64) -> Option<u32> {
    read_at(r, pos).map(u32::from_le_bytes)
}

fn read_u64<R: Read + Seek>(r: &mut R, pos: u64) -> Option<u64> {
    read_at(r, pos).map(u64::from_le_bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
        let mut v = vec![opcode];
        v.extend_from_slice(&(body.len() as u64).to_le_bytes());
        v.extend_from_slice(body);
        v
    }

    /// A file of one uncompressed chunk holding `records`, declared `records_len` long.
    fn file(records: &[u8], records_len: u64) -> Vec<u8> {
        let mut chunk = vec![0u8; 24];
        chunk.extend_from_slice(&0u32.to_le_bytes()); // crc
        chunk.extend_from_slice(&0u32.to_le_bytes()); // compression ""
        chunk.extend_from_slice(&records_len.to_le_bytes());
        chunk.extend_from_slice(records);
        let mut f = b"\x89MCAP0\r\n".to_vec();
        f.extend(record(OP_CHUNK, &chunk));
        f.extend(record(OP_FOOTER, &[0u8; 20]));
        f
    }

    #[test]
    fn records_that_tile_the_chunk_pass() {
        let recs = [record(0x05, &[1, 2, 3]), record(0x05, &[])].concat();
        let f = file(&recs, recs.len() as u64);
        assert_eq!(check_uncompressed_chunks(&mut Cursor::new(f)), Ok(()));
    }

    #[test]
    fn a_record_past_its_chunk_is_an_error() {
        let recs = [record(0x05, &[1, 2, 3]), record(0x05, &[9; 10])].concat();
        // The second record's body runs 4 bytes past the declared records.
        let f = file(&recs, recs.len() as u64 - 4);
        let e = check_uncompressed_chunks(&mut Cursor::new(f)).unwrap_err();
        assert!(e.contains("a record at byte 69"), "{e}");
        // A head cut by the chunk's end.
        let f = file(&recs, 12 + 5);
        let e = check_uncompressed_chunks(&mut Cursor::new(f)).unwrap_err();
        assert!(e.contains("a record head"), "{e}");
    }

    #[test]
    fn a_record_past_its_chunk_in_a_truncated_file_is_an_error() {
        let recs = [record(0x05, &[1, 2, 3]), record(0x05, &[9; 10])].concat();
        let mut f = file(&recs, recs.len() as u64 - 4);
        f.truncate(f.len() - 20 - 9 - 2);
        let e = check_uncompressed_chunks(&mut Cursor::new(f)).unwrap_err();
        assert!(e.contains("a record at byte 69"), "{e}");
    }

    #[test]
    fn truncated_files_are_left_to_the_reader() {
        let recs = record(0x05, &[1, 2, 3]);
        let mut f = file(&recs, recs.len() as u64);
        f.truncate(30);
        assert_eq!(check_uncompressed_chunks(&mut Cursor::new(f)), Ok(()));
        assert_eq!(check_uncompressed_chunks(&mut Cursor::new(vec![])), Ok(()));
    }
}
