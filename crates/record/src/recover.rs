//! A recording cut short (a kill, a full disk) written out again as a complete MCAP file.

use super::*;

/// What [`recover`] wrote.
#[derive(Debug, Clone)]
pub struct Recovered {
    /// Messages per channel (as [`Recording::counts`]).
    pub counts: Counts,
    /// Why the input ends early (`None`: it was complete).
    pub cut_short: Option<String>,
}

/// Writes the readable records of a recording (one cut short by a kill or a full disk) out
/// as a complete MCAP file: the same schemas, channels and messages (log times, sequence
/// numbers and data unchanged), with a summary, indexes and a footer, so the MCAP libraries'
/// readers open it. The input must read as a recording ([`read`]); its replay and the
/// output's are the same.
pub fn recover<W: Write + Seek>(bytes: &[u8], out: W) -> Result<Recovered, String> {
    let rec = read(bytes)?;
    let scan = scan::scan(bytes)?;
    let mut w = mcap::Writer::new(out).map_err(|e| mcap_error("MCAP", e))?;
    let (mut schemas, mut channels) = (HashMap::new(), HashMap::new());
    for item in &scan.items {
        match item {
            scan::Item::Schema(s) => {
                let id = w.add_schema(s.name, s.encoding, s.data).map_err(|e| mcap_error("MCAP schema", e))?;
                schemas.insert(s.id, id);
            }
            scan::Item::Channel(c) => {
                let schema = if c.schema_id == 0 {
                    0
                } else {
                    *schemas.get(&c.schema_id).ok_or_else(|| format!("channel {} has an unknown schema", c.topic))?
                };
                let id = w
                    .add_channel(schema, c.topic, c.encoding, &c.metadata)
                    .map_err(|e| mcap_error("MCAP channel", e))?;
                channels.insert(c.id, id);
            }
            scan::Item::Message(m) => {
                let channel_id = *channels.get(&m.channel_id).ok_or("a message on an unknown channel")?;
                let header = mcap::records::MessageHeader {
                    channel_id,
                    sequence: m.sequence,
                    log_time: m.log_time,
                    publish_time: m.publish_time,
                };
                w.write_to_known_channel(&header, m.data).map_err(|e| mcap_error("MCAP write", e))?;
            }
        }
    }
    w.finish().map_err(|e| mcap_error("MCAP finish", e))?;
    Ok(Recovered { counts: rec.counts, cut_short: rec.cut_short })
}
