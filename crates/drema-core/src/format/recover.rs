//! Cut-off MCAP files (a recorder killed, a battery that died): where the readable part ends and
//! what was lost after it, as `mcap recover` reads them.
//!
//! An MCAP file is the magic, then records (`opcode: u8`, `length: u64` little-endian, body),
//! then the footer and the magic again. A file cut off mid-record has no footer; everything up
//! to the last complete top-level record is still valid — chunks carry their own CRC — and the
//! cut record is lost. When the cut record is a chunk, its header (if it survived) gives the log
//! time span it covered, and the surviving part of its compressed records is decompressed as far
//! as it goes to count the messages known to be lost.

use std::io::Read;

const MAGIC: &[u8] = b"\x89MCAP0\r\n";
const OP_FOOTER: u8 = 0x02;
const OP_MESSAGE: u8 = 0x05;
const OP_CHUNK: u8 = 0x06;
const OP_DATA_END: u8 = 0x0F;

/// What a cut-off MCAP file lost.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Truncation {
    /// Bytes of the file that are readable (up to the end of its last complete record).
    pub readable_bytes: u64,
    /// The file's size, bytes.
    pub file_bytes: u64,
    /// Messages known to be lost: complete message records in the surviving part of the cut
    /// chunk (or 1 for a cut top-level message). More may have been in the chunk's lost bytes.
    pub lost_messages_at_least: u64,
    /// Log times (ns) the cut chunk covered (from its header), when it survived: the span lost.
    pub lost_span_ns: Option<(u64, u64)>,
    /// Whether the cut fell in the data section (messages lost) rather than the summary
    /// (indexes and statistics only: no message lost).
    pub in_data: bool,
    /// Messages read from the readable part.
    pub kept_messages: u64,
    /// Earliest and latest log time (ns) of the messages read.
    pub kept_span_ns: Option<(u64, u64)>,
}

impl Truncation {
    /// Messages the lost span would hold at the readable part's average rate (at least
    /// [`lost_messages_at_least`](Self::lost_messages_at_least)); `None` without a span.
    pub fn estimated_lost(&self) -> Option<u64> {
        let (a, b) = self.lost_span_ns?;
        let (ka, kb) = self.kept_span_ns?;
        let rate = self.kept_messages as f64 / (kb.saturating_sub(ka).max(1)) as f64;
        let estimate = (rate * (b.saturating_sub(a) as f64)).round() as u64;
        Some(estimate.max(self.lost_messages_at_least))
    }
}

/// Where a file's readable part ends; `None` when the file is complete (footer and end magic).
/// `max_record` bounds a record's declared length: a longer one is damage, not a cut, and is
/// left for the validating reader to refuse.
pub(crate) fn find_cut(bytes: &[u8], max_record: u64) -> Option<Truncation> {
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return None; // not an MCAP file at all: the reader says so
    }
    let total = bytes.len() as u64;
    let mut pos = MAGIC.len();
    let mut in_data = true;
    let cut = |at: usize, lost: u64, span: Option<(u64, u64)>, in_data: bool| Truncation {
        readable_bytes: at as u64,
        file_bytes: total,
        lost_messages_at_least: lost,
        lost_span_ns: span,
        in_data,
        kept_messages: 0,
        kept_span_ns: None,
    };
    loop {
        if pos == bytes.len() {
            // Ends on a record boundary without a footer: nothing of the data is lost.
            return Some(cut(pos, 0, None, in_data));
        }
        if bytes.len() - pos < 9 {
            return Some(cut(pos, 0, None, in_data));
        }
        let opcode = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().ok()?);
        if len > max_record {
            return None;
        }
        let body = pos + 9;
        let available = (bytes.len() - body) as u64;
        if len > available {
            let partial = &bytes[body..];
            let (lost, span) = match opcode {
                OP_CHUNK if in_data => chunk_loss(partial, max_record),
                OP_MESSAGE if in_data => (1, message_time(partial).map(|t| (t, t))),
                _ => (0, None),
            };
            return Some(cut(pos, lost, span, in_data));
        }
        let end = body + len as usize;
        match opcode {
            OP_DATA_END => in_data = false,
            OP_FOOTER => {
                // A complete file ends with the magic right after the footer.
                return if bytes[end..].starts_with(MAGIC) {
                    None
                } else {
                    Some(cut(end, 0, None, false))
                };
            }
            _ => {}
        }
        pos = end;
    }
}

fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

/// A message record body's log time: channel id (u16), sequence (u32), log time (u64).
fn message_time(body: &[u8]) -> Option<u64> {
    u64_at(body, 6)
}

/// From the surviving start of a chunk's body: the messages known lost and the span it covered.
fn chunk_loss(body: &[u8], max_record: u64) -> (u64, Option<(u64, u64)>) {
    // message_start_time u64, message_end_time u64, uncompressed_size u64,
    // uncompressed_crc u32, compression (u32 length + bytes), records (u64 length + bytes).
    let span = u64_at(body, 0).zip(u64_at(body, 8));
    let Some(uncompressed) = u64_at(body, 16) else {
        return (0, span);
    };
    let Some(name_len) = u32_at(body, 28) else {
        return (0, span);
    };
    let name_end = 32 + name_len as usize;
    let Some(compression) = body.get(32..name_end) else {
        return (0, span);
    };
    let Some(records) = body.get(name_end + 8..) else {
        return (0, span);
    };
    let limit = uncompressed.min(max_record);
    let mut out = Vec::new();
    // Decompress as far as the surviving bytes go; the error at their end is expected.
    let _ = match compression {
        b"" => {
            out.extend_from_slice(records);
            Ok(0)
        }
        b"zstd" => zstd::stream::read::Decoder::new(records)
            .and_then(|d| d.take(limit).read_to_end(&mut out)),
        b"lz4" => lz4::Decoder::new(records).and_then(|d| d.take(limit).read_to_end(&mut out)),
        _ => Ok(0),
    };
    let mut count = 0;
    let mut pos = 0usize;
    while let Some(len) = u64_at(&out, pos + 1) {
        let end = (pos as u64 + 9).saturating_add(len);
        if end > out.len() as u64 {
            break;
        }
        if out[pos] == OP_MESSAGE {
            count += 1;
        }
        pos = end as usize;
    }
    (count, span)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    /// An MCAP file of `n` messages in chunks of about `chunk` bytes, written by the mcap crate.
    fn file(n: u64, chunk: Option<u64>, compression: Option<mcap::Compression>) -> Vec<u8> {
        let mut buf = std::io::Cursor::new(Vec::new());
        let mut w = mcap::WriteOptions::new()
            .chunk_size(chunk)
            .use_chunks(chunk.is_some())
            .compression(compression)
            .profile("ros2")
            .create(&mut buf)
            .unwrap();
        let ch = w
            .add_channel(0, "/t", "cdr", &BTreeMap::new())
            .expect("channel");
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        for i in 0..n {
            // Incompressible payloads, so that a chunk spans several compression blocks.
            let payload: Vec<u8> = (0..5_000)
                .map(|_| {
                    x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                    (x >> 56) as u8
                })
                .collect();
            let header = mcap::records::MessageHeader {
                channel_id: ch,
                sequence: i as u32,
                log_time: 1_000 + i,
                publish_time: 1_000 + i,
            };
            w.write_to_known_channel(&header, &payload).unwrap();
        }
        w.finish().unwrap();
        drop(w);
        buf.into_inner()
    }

    #[test]
    fn a_complete_file_has_no_cut() {
        for c in [
            None,
            Some(mcap::Compression::Zstd),
            Some(mcap::Compression::Lz4),
        ] {
            assert_eq!(find_cut(&file(50, Some(40_000), c), 1 << 30), None);
        }
        assert_eq!(find_cut(&file(50, None, None), 1 << 30), None);
    }

    /// The (offset, length) of every top-level chunk record of a complete file.
    fn chunks(bytes: &[u8]) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        let mut pos = MAGIC.len();
        while pos + 9 <= bytes.len() {
            let len = u64_at(bytes, pos + 1).unwrap() as usize;
            if bytes[pos] == OP_CHUNK {
                out.push((pos, 9 + len));
            }
            pos += 9 + len;
        }
        out
    }

    #[test]
    fn a_file_cut_inside_a_chunk_keeps_its_complete_chunks_and_counts_what_was_lost() {
        for c in [
            None,
            Some(mcap::Compression::Zstd),
            Some(mcap::Compression::Lz4),
        ] {
            let whole = file(200, Some(400_000), c);
            let list = chunks(&whole);
            assert!(list.len() >= 3, "{c:?}: {} chunks", list.len());
            // Cut 90 % into the third chunk.
            let (at, len) = list[2];
            let t = find_cut(&whole[..at + len * 9 / 10], 1 << 30).expect("a cut");
            assert!(t.in_data, "{c:?}");
            assert_eq!(
                t.readable_bytes, at as u64,
                "{c:?}: readable up to the cut chunk"
            );
            let (a, b) = t.lost_span_ns.expect("the chunk header survived");
            assert!(a >= 1_000 && b < 1_200 && a < b, "{a} {b}");
            // The messages found lost lie inside the chunk's span (one message per ns here):
            // at least half of them are counted, as 90 % of the chunk's bytes survived.
            let in_chunk = b - a + 1;
            assert!(t.lost_messages_at_least <= in_chunk, "{c:?} {t:?}");
            assert!(2 * t.lost_messages_at_least >= in_chunk, "{c:?} {t:?}");
        }
    }

    #[test]
    fn a_file_cut_in_its_summary_lost_no_message() {
        let whole = file(20, Some(1_000_000), None);
        // The last 40 bytes are the footer's tail and the magic: summary-side only.
        let t = find_cut(&whole[..whole.len() - 12], 1 << 30).expect("a cut");
        assert_eq!(t.lost_messages_at_least, 0);
        assert!(!t.in_data);
    }
}
