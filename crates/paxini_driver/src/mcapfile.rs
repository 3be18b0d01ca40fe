//! `info` and `recover` on MCAP files.
use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::BufWriter;
use std::path::Path;

use mcap::read::Options;
use mcap::records::Record;
use serde::Serialize;

use crate::error::{DriverError, Result};

fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| DriverError::io(format!("cannot read {}", path.display()), e))
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct ChannelInfo {
    pub topic: String,
    pub schema: String,
    pub messages: u64,
    pub first_ns: u64,
    pub last_ns: u64,
    pub rate_hz: f64,
    pub median_gap_ms: f64,
    pub max_gap_ms: f64,
    /// Gaps longer than 3x the median period.
    pub long_gaps: u64,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct FileInfo {
    pub path: String,
    pub messages: u64,
    pub duration_s: f64,
    pub first_ns: u64,
    pub last_ns: u64,
    pub channels: Vec<ChannelInfo>,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    pub has_summary: bool,
}

pub fn info(path: &Path) -> Result<FileInfo> {
    let buf = read_file(path)?;
    let has_summary = mcap::Summary::read(&buf).ok().flatten().is_some();
    let mut times: BTreeMap<String, (String, Vec<u64>)> = BTreeMap::new();
    let mut metadata = BTreeMap::new();
    for r in mcap::read::ChunkFlattener::new_with_options(&buf, Options::IgnoreEndMagic.into())? {
        if let Ok(Record::Metadata(m)) = r {
            metadata.insert(m.name, m.metadata);
        }
    }
    for m in mcap::MessageStream::new_with_options(&buf, Options::IgnoreEndMagic.into())? {
        let m = m.map_err(|e| DriverError::Mcap(format!("{}: {e} (try `tacdex-log recover`)", path.display())))?;
        let e = times
            .entry(m.channel.topic.clone())
            .or_insert_with(|| (m.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(), Vec::new()));
        e.1.push(m.log_time);
    }
    let mut fi = FileInfo { path: path.display().to_string(), has_summary, metadata, ..Default::default() };
    let mut first = u64::MAX;
    let mut last = 0;
    for (topic, (schema, mut t)) in times {
        t.sort_unstable();
        let n = t.len() as u64;
        let (f, l) = (t[0], *t.last().expect("non-empty"));
        first = first.min(f);
        last = last.max(l);
        let mut gaps: Vec<u64> = t.windows(2).map(|w| w[1] - w[0]).collect();
        gaps.sort_unstable();
        let median = gaps.get(gaps.len() / 2).copied().unwrap_or(0);
        let max = gaps.last().copied().unwrap_or(0);
        let long = gaps.iter().filter(|&&g| median > 0 && g > 3 * median).count() as u64;
        fi.messages += n;
        fi.channels.push(ChannelInfo {
            topic,
            schema,
            messages: n,
            first_ns: f,
            last_ns: l,
            rate_hz: if l > f { (n - 1) as f64 / ((l - f) as f64 * 1e-9) } else { 0.0 },
            median_gap_ms: median as f64 * 1e-6,
            max_gap_ms: max as f64 * 1e-6,
            long_gaps: long,
        });
    }
    if fi.messages > 0 {
        fi.first_ns = first;
        fi.last_ns = last;
        fi.duration_s = (last - first) as f64 * 1e-9;
    }
    Ok(fi)
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct RecoverSummary {
    pub messages: u64,
    pub channels: u64,
    pub metadata: u64,
    /// The input ended (or broke) before its footer.
    pub truncated: bool,
    pub error: Option<String>,
    pub last_ns: Option<u64>,
}

/// Copy every readable schema, channel, message and metadata record of `input` into a new,
/// complete `output` (written to a temporary file, then renamed).
pub fn recover(input: &Path, output: &Path) -> Result<RecoverSummary> {
    let buf = read_file(input)?;
    let tmp = output.with_extension("mcap.partial");
    let f = std::fs::File::create(&tmp).map_err(|e| DriverError::io(format!("cannot create {}", tmp.display()), e))?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .library(format!("tacdex-log recover {}", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::new(f))?;
    let mut s = RecoverSummary::default();
    let mut schemas: HashMap<u16, u16> = HashMap::new();
    let mut channels: HashMap<u16, u16> = HashMap::new();
    let mut seen_footer = false;
    let mut meta_seen = HashSet::new();
    for r in mcap::read::ChunkFlattener::new_with_options(&buf, Options::IgnoreEndMagic.into())? {
        let r = match r {
            Ok(r) => r,
            Err(e) => {
                s.error = Some(e.to_string());
                break;
            }
        };
        match r {
            Record::Schema { header, data } => {
                if let std::collections::hash_map::Entry::Vacant(v) = schemas.entry(header.id) {
                    v.insert(w.add_schema(&header.name, &header.encoding, &data)?);
                }
            }
            Record::Channel(c) => {
                if let std::collections::hash_map::Entry::Vacant(v) = channels.entry(c.id) {
                    let sid = if c.schema_id == 0 { 0 } else { *schemas.get(&c.schema_id).unwrap_or(&0) };
                    v.insert(w.add_channel(sid, &c.topic, &c.message_encoding, &c.metadata)?);
                    s.channels += 1;
                }
            }
            Record::Message { header, data } => {
                if let Some(&c) = channels.get(&header.channel_id) {
                    let h = mcap::records::MessageHeader { channel_id: c, ..header };
                    w.write_to_known_channel(&h, &data)?;
                    s.messages += 1;
                    s.last_ns = Some(s.last_ns.map_or(header.log_time, |l| l.max(header.log_time)));
                }
            }
            Record::Metadata(m) => {
                // Split files repeat metadata; the summary section may list it again.
                if meta_seen.insert((m.name.clone(), format!("{:?}", m.metadata))) {
                    w.write_metadata(&m)?;
                    s.metadata += 1;
                }
            }
            Record::Footer(_) => seen_footer = true,
            _ => {}
        }
    }
    s.truncated = !seen_footer;
    w.finish()?;
    drop(w);
    std::fs::rename(&tmp, output).map_err(|e| DriverError::io(format!("cannot rename to {}", output.display()), e))?;
    Ok(s)
}
