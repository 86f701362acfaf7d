//! The recording's records, walked by hand: every length is checked against the bytes that
//! are left before anything is sliced, so a hostile or damaged file is an error, never a
//! panic (mcap 0.26's readers wrapped a record length near 2^64). Only what reblend writes is
//! read: uncompressed chunks, schemas, channels and messages; the summary after the data end
//! record is not needed and not read.
//!
//! A file cut short (a daemon killed, a full disk) is told from a damaged one: the chunk being
//! written when the writer stopped has the placeholder length `u64::MAX`, and a file cut
//! inside a record leaves a chunk whose header agrees with its length. The whole records of
//! such a last chunk are read; any other length that overruns the file is damage.

use std::collections::BTreeMap;

/// The MCAP magic, at both ends of a finished file.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

const OP_HEADER: u8 = 0x01;
const OP_SCHEMA: u8 = 0x03;
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;
const OP_CHUNK: u8 = 0x06;
const OP_DATA_END: u8 = 0x0F;

/// A record length above this that overruns the file is damage, not a cut.
const PLAUSIBLE: u64 = 1 << 40;

/// A schema record.
#[derive(Debug, Clone)]
pub struct Schema<'a> {
    pub id: u16,
    pub name: &'a str,
    pub encoding: &'a str,
    pub data: &'a [u8],
}

/// A channel record.
#[derive(Debug, Clone)]
pub struct Channel<'a> {
    pub id: u16,
    pub schema_id: u16,
    pub topic: &'a str,
    pub encoding: &'a str,
    pub metadata: BTreeMap<String, String>,
}

/// A message record.
#[derive(Debug, Clone)]
pub struct Message<'a> {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: &'a [u8],
}

/// One record a recording holds, in file order.
#[derive(Debug, Clone)]
pub enum Item<'a> {
    Schema(Schema<'a>),
    Channel(Channel<'a>),
    Message(Message<'a>),
}

/// Where and why a file ends before its end.
#[derive(Debug, Clone)]
pub struct Cut {
    /// The file's length \[bytes\].
    pub len: usize,
    /// Bytes of it read (the whole records before the cut).
    pub read: usize,
    /// Whole chunks before the cut.
    pub chunks: usize,
    /// What the cut is.
    pub why: String,
}

/// What a file holds.
#[derive(Debug, Clone, Default)]
pub struct Scan<'a> {
    pub items: Vec<Item<'a>>,
    /// `None`: the file has its data end record.
    pub cut: Option<Cut>,
}

struct Bytes<'a> {
    b: &'a [u8],
    what: &'static str,
}

impl<'a> Bytes<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        if n > self.b.len() {
            return Err(format!("{}: a field of {n} bytes overruns the record ({} left)", self.what, self.b.len()));
        }
        let (h, t) = self.b.split_at(n);
        self.b = t;
        Ok(h)
    }
    fn u16(&mut self) -> Result<u16, String> {
        Ok(u16::from_le_bytes(self.take(2)?.try_into().unwrap_or_default()))
    }
    fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap_or_default()))
    }
    fn u64(&mut self) -> Result<u64, String> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().unwrap_or_default()))
    }
    fn bytes32(&mut self) -> Result<&'a [u8], String> {
        let n = self.u32()? as usize;
        self.take(n)
    }
    fn str(&mut self) -> Result<&'a str, String> {
        let what = self.what;
        std::str::from_utf8(self.bytes32()?).map_err(|_| format!("{what}: a string is not UTF-8"))
    }
}

fn crc32(data: &[u8]) -> u32 {
    static TABLE: std::sync::OnceLock<[u32; 256]> = std::sync::OnceLock::new();
    let t = TABLE.get_or_init(|| {
        let mut t = [0u32; 256];
        for (i, e) in t.iter_mut().enumerate() {
            let mut c = i as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
            }
            *e = c;
        }
        t
    });
    !data.iter().fold(!0u32, |c, &b| t[((c ^ b as u32) & 0xFF) as usize] ^ (c >> 8))
}

fn item(op: u8, body: &[u8]) -> Result<Option<Item<'_>>, String> {
    Ok(Some(match op {
        OP_SCHEMA => {
            let mut r = Bytes { b: body, what: "schema record" };
            Item::Schema(Schema { id: r.u16()?, name: r.str()?, encoding: r.str()?, data: r.bytes32()? })
        }
        OP_CHANNEL => {
            let mut r = Bytes { b: body, what: "channel record" };
            let (id, schema_id, topic, encoding) = (r.u16()?, r.u16()?, r.str()?, r.str()?);
            let mut m = Bytes { b: r.bytes32()?, what: "channel metadata" };
            let mut metadata = BTreeMap::new();
            while !m.b.is_empty() {
                metadata.insert(m.str()?.to_string(), m.str()?.to_string());
            }
            Item::Channel(Channel { id, schema_id, topic, encoding, metadata })
        }
        OP_MESSAGE => {
            let mut r = Bytes { b: body, what: "message record" };
            Item::Message(Message {
                channel_id: r.u16()?,
                sequence: r.u32()?,
                log_time: r.u64()?,
                publish_time: r.u64()?,
                data: r.b,
            })
        }
        _ => return Ok(None),
    }))
}

/// The records of a chunk's `records` bytes. `whole`: the chunk is complete, so a record
/// that overruns it is damage; otherwise (the chunk the file was cut in) the records end at
/// the first one not wholly there. Returns the records and whether all bytes were read.
fn chunk_records<'a>(mut b: &'a [u8], whole: bool, at: usize) -> Result<(Vec<Item<'a>>, bool), String> {
    let mut items = Vec::new();
    while !b.is_empty() {
        if b.len() < 9 {
            return if whole {
                Err(format!("the chunk at byte {at} ends inside a record: damaged"))
            } else {
                Ok((items, false))
            };
        }
        let op = b[0];
        let len = u64::from_le_bytes(b[1..9].try_into().unwrap_or_default());
        if len > (b.len() - 9) as u64 {
            return if whole {
                Err(format!("the chunk at byte {at} holds a record of {len} bytes with {} left: damaged", b.len() - 9))
            } else {
                Ok((items, false))
            };
        }
        let (body, rest) = b[9..].split_at(len as usize);
        if let Some(i) = item(op, body).map_err(|e| format!("the chunk at byte {at}: {e}"))? {
            items.push(i);
        }
        b = rest;
    }
    Ok((items, true))
}

/// Walks an MCAP file's records (see the module doc).
pub fn scan(bytes: &[u8]) -> Result<Scan<'_>, String> {
    if bytes.len() < MAGIC.len() {
        return if MAGIC.starts_with(bytes) {
            Err(format!("the recording is cut short: {} bytes, not even the MCAP magic", bytes.len()))
        } else {
            Err("not an MCAP file (no MCAP magic)".into())
        };
    }
    if &bytes[..8] != MAGIC {
        return Err("not an MCAP file (no MCAP magic)".into());
    }
    let mut out = Scan::default();
    let mut pos = MAGIC.len();
    let mut chunks = 0usize;
    let cut = |read: usize, chunks: usize, why: String| Cut { len: bytes.len(), read, chunks, why };
    while pos < bytes.len() {
        let left = bytes.len() - pos;
        if left < 9 {
            out.cut =
                Some(cut(pos, chunks, format!("the file ends inside a record's opcode and length at byte {pos}")));
            return Ok(out);
        }
        let op = bytes[pos];
        if pos == MAGIC.len() && op != OP_HEADER {
            return Err("not an MCAP file (no header record after the magic)".into());
        }
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap_or_default());
        let body_at = pos + 9;
        let avail = (left - 9) as u64;
        if op == OP_CHUNK {
            // The chunk's header: times, sizes, CRC, compression, then its records.
            let fixed = 8 + 8 + 8 + 4;
            let head = &bytes[body_at..body_at + (left - 9).min(fixed + 4)];
            if head.len() < fixed + 4 {
                out.cut = Some(cut(pos, chunks, format!("the file ends inside the header of the chunk at byte {pos}")));
                return Ok(out);
            }
            let uncompressed = u64::from_le_bytes(head[16..24].try_into().unwrap_or_default());
            let crc = u32::from_le_bytes(head[24..28].try_into().unwrap_or_default());
            let comp_len = u32::from_le_bytes(head[28..32].try_into().unwrap_or_default()) as u64;
            let records_at = fixed as u64 + 4 + comp_len + 8; // offset of the records in the body
            if records_at > avail {
                if comp_len > 64 {
                    return Err(format!("the chunk at byte {pos} names a compression of {comp_len} bytes: damaged"));
                }
                out.cut = Some(cut(pos, chunks, format!("the file ends inside the header of the chunk at byte {pos}")));
                return Ok(out);
            }
            let comp_at = body_at + fixed + 4;
            if comp_len != 0 {
                let name = String::from_utf8_lossy(&bytes[comp_at..comp_at + comp_len as usize]);
                return Err(format!(
                    "the chunk at byte {pos} is compressed ({name:?}): reblend writes none and reads none"
                ));
            }
            let rl_at = comp_at + comp_len as usize;
            let records_len = u64::from_le_bytes(bytes[rl_at..rl_at + 8].try_into().unwrap_or_default());
            let records = &bytes[rl_at + 8..];
            let open = len == u64::MAX && records_len == u64::MAX;
            if open || len > avail {
                // Cut short while this chunk was written, or damaged.
                if !open && (records_at.checked_add(records_len) != Some(len) || len > PLAUSIBLE) {
                    return Err(format!(
                        "the chunk at byte {pos} claims {len} bytes ({records_len} of records) with {avail} left in the file: damaged"
                    ));
                }
                let (items, _) = chunk_records(records, false, pos)?;
                let n = items.len();
                out.items.extend(items);
                let state = if open { "the chunk being written when the writer stopped" } else { "a chunk cut inside" };
                out.cut = Some(cut(
                    pos,
                    chunks,
                    format!("the file ends in {state} at byte {pos} ({n} whole records of it read)"),
                ));
                return Ok(out);
            }
            if records_at.checked_add(records_len) != Some(len) {
                return Err(format!(
                    "the chunk at byte {pos} is {len} bytes but its header says {records_at} + {records_len}: damaged"
                ));
            }
            if uncompressed != records_len {
                return Err(format!(
                    "the chunk at byte {pos}: {records_len} bytes of records, its header says {uncompressed}: damaged"
                ));
            }
            let records = &records[..records_len as usize];
            if crc != 0 && crc32(records) != crc {
                return Err(format!("the chunk at byte {pos} fails its CRC: damaged"));
            }
            let (items, _) = chunk_records(records, true, pos)?;
            out.items.extend(items);
            chunks += 1;
            pos = body_at + len as usize;
            continue;
        }
        if len > avail {
            if len > PLAUSIBLE {
                return Err(format!(
                    "the record at byte {pos} claims {len} bytes with {avail} left in the file: damaged"
                ));
            }
            out.cut = Some(cut(pos, chunks, format!("the file ends inside the record at byte {pos} ({len} bytes)")));
            return Ok(out);
        }
        let body = &bytes[body_at..body_at + len as usize];
        if op == OP_DATA_END {
            return Ok(out);
        }
        if let Some(i) = item(op, body).map_err(|e| format!("byte {pos}: {e}"))? {
            out.items.push(i);
        }
        pos = body_at + len as usize;
    }
    out.cut = Some(cut(pos, chunks, format!("the file ends at byte {pos} without its data end record")));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_is_ieee() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }
}
