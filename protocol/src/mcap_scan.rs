//! A scan of an MCAP file's top-level records, chunks skipped over by their length: its
//! metadata records and the log-time span from the chunk headers, also of a file cut short
//! (a crash), which the `mcap` crate's summary reader refuses. Messages themselves are
//! read by [`crate::read_log_bytes`]. Hand-written because it reads only record headers:
//! the crate's linear reader would decompress every chunk to find the span.

use std::collections::BTreeMap;

/// The 8 bytes that open (and close) every MCAP file.
pub const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";
const OP_FOOTER: u8 = 0x02;
const OP_CHUNK: u8 = 0x06;
const OP_METADATA: u8 = 0x0C;
const OP_DATA_END: u8 = 0x0F;

/// What [`scan_log`] found.
#[derive(Debug, Default)]
pub struct LogScan {
    /// Metadata records by name (the last of a name wins).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// First and last log time of the complete chunks, ns; `None` without one.
    pub log_time_span: Option<(u64, u64)>,
}

struct Cursor<'a>(&'a [u8]);

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        if self.0.len() < n {
            return None;
        }
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        Some(a)
    }
    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
    fn string(&mut self) -> Option<String> {
        let n = self.u32()? as usize;
        String::from_utf8(self.take(n)?.to_vec()).ok()
    }
}

fn metadata(body: &[u8]) -> Option<(String, BTreeMap<String, String>)> {
    let mut c = Cursor(body);
    let name = c.string()?;
    let len = c.u32()? as usize;
    let mut map = Cursor(c.take(len)?);
    let mut out = BTreeMap::new();
    while !map.0.is_empty() {
        let k = map.string()?;
        let v = map.string()?;
        out.insert(k, v);
    }
    Some((name, out))
}

/// Scans `bytes` (a whole MCAP file, or the start of one) up to the data end, the footer,
/// or the first incomplete record.
pub fn scan_log(bytes: &[u8]) -> LogScan {
    let mut scan = LogScan::default();
    let mut c = Cursor(&bytes[MCAP_MAGIC.len().min(bytes.len())..]);
    let mut span: Option<(u64, u64)> = None;
    while let Some(op) = c.take(1).map(|b| b[0]) {
        let Some(len) = c.u64() else { break };
        let Some(body) = usize::try_from(len).ok().and_then(|n| c.take(n)) else {
            break; // cut off inside this record
        };
        match op {
            OP_METADATA => {
                if let Some((name, map)) = metadata(body) {
                    scan.metadata.insert(name, map);
                }
            }
            OP_CHUNK => {
                let mut b = Cursor(body);
                if let (Some(start), Some(end)) = (b.u64(), b.u64()) {
                    span = Some(match span {
                        None => (start, end),
                        Some((s, e)) => (s.min(start), e.max(end)),
                    });
                }
            }
            OP_DATA_END | OP_FOOTER => break,
            _ => {}
        }
    }
    scan.log_time_span = span;
    scan
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::{LogOptions, McapLog, MsgHeader};

    #[test]
    fn scan_reads_metadata_and_span_of_complete_and_cut_files() {
        let mut bytes = std::io::Cursor::new(Vec::new());
        {
            let mut log = McapLog::new(&mut bytes, LogOptions::default()).unwrap();
            log.write_metadata(
                "shoal.config",
                BTreeMap::from([("toml".into(), "fleet = \"x\"\n".into())]),
            )
            .unwrap();
            for i in 0..10u64 {
                let imu = crate::Imu {
                    header: MsgHeader::new(i, 0),
                    ..Default::default()
                };
                log.write("shoal/x/vehicles/a/telemetry/imu", 100 + i, i, &imu)
                    .unwrap();
                if i == 4 {
                    log.flush().unwrap();
                }
            }
            log.finish().unwrap();
        }
        let bytes = bytes.into_inner();
        let s = scan_log(&bytes);
        assert_eq!(s.metadata["shoal.config"]["toml"], "fleet = \"x\"\n");
        assert_eq!(s.log_time_span, Some((100, 109)));
        // Without the footer and summary: the same from the data section.
        let s = scan_log(&bytes[..bytes.len() - 40]);
        assert_eq!(s.metadata.len(), 1);
        assert_eq!(s.log_time_span, Some((100, 109)));
        // Cut short anywhere: never a panic, and what is complete is found.
        for cut in 0..bytes.len() {
            let s = scan_log(&bytes[..cut]);
            if let Some((start, end)) = s.log_time_span {
                assert_eq!(start, 100);
                assert!(end == 104 || end == 109, "{end}");
            }
        }
    }
}
