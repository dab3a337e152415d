//! Length checks inside MCAP records, before the `mcap` crate parses them. Its parser reserves
//! each string's and map's declared length up front, so a record of a few bytes that declares a
//! 4 GiB string asks the allocator for 4 GiB (found by `fuzz/`: `mcap_summary`, `mcap_stream`).
//! Every length prefix must fit in what is left of its record, and so must the fixed fields the
//! parser slices without checking (an attachment's CRC: a record that ends before it made the
//! parser panic, also found by `mcap_stream`).

/// Checks the length prefixes of the body of one record (`opcode` as in the MCAP spec).
/// Records without variable-length fields, and unknown opcodes, pass.
pub fn check_record(opcode: u8, body: &[u8]) -> Result<(), String> {
    let mut w = Walk { body, at: 0 };
    let what = |e: String| format!("record with opcode {opcode:#04x}: {e}");
    match opcode {
        0x01 => w.strings(2), // header
        0x03 => w
            .skip(2)
            .and_then(|w| w.strings(2))
            .and_then(|w| w.bytes_u32()), // schema
        0x04 => w
            .skip(4)
            .and_then(|w| w.strings(2))
            .and_then(|w| w.string_map()), // channel
        0x06 => w
            .skip(28)
            .and_then(|w| w.string())
            .and_then(|w| w.bytes_u64()), // chunk
        0x07 => w.skip(2).and_then(|w| w.bytes_u32()), // message index
        0x08 => w
            .skip(32)
            .and_then(|w| w.bytes_u32())
            .and_then(|w| w.skip(8))
            .and_then(|w| w.string()), // chunk index
        0x09 => w
            .skip(16)
            .and_then(|w| w.strings(2))
            .and_then(|w| w.bytes_u64())
            .and_then(|w| w.skip(4)), // attachment, its data and CRC
        0x0A => w.skip(40).and_then(|w| w.strings(2)), // attachment index
        0x0B => w.skip(42).and_then(|w| w.bytes_u32()), // statistics
        0x0C => w.string().and_then(|w| w.string_map()), // metadata
        0x0D => w.skip(16).and_then(|w| w.string()), // metadata index
        _ => Ok(&mut w),
    }
    .map(|_| ())
    .map_err(what)
}

/// The records of a section (`opcode, u64 length, body` repeated, as the summary section and
/// a chunk's decompressed records are): each one's offset in `bytes`, opcode and body, or an
/// error for a header or body that runs past the end (the last item then).
pub fn records(bytes: &[u8]) -> impl Iterator<Item = Result<(usize, u8, &[u8]), String>> {
    let mut at = 0usize;
    std::iter::from_fn(move || {
        if at >= bytes.len() {
            return None;
        }
        let start = at;
        at = usize::MAX; // an error ends the walk
        let Some(header) = bytes.get(start..start + 9) else {
            return Some(Err(format!("a record header cut short at byte {start}")));
        };
        let opcode = header[0];
        let len = u64::from_le_bytes(header[1..9].try_into().unwrap_or([0; 8]));
        let Some(body) = usize::try_from(len)
            .ok()
            .and_then(|len| bytes.get(start + 9..(start + 9).checked_add(len)?))
        else {
            return Some(Err(format!(
                "a record at byte {start} declares {len} bytes, past the end of its section"
            )));
        };
        at = start + 9 + body.len();
        Some(Ok((start, opcode, body)))
    })
}

/// Checks every record of a section (see [`records`]) of `bytes`.
pub fn check_section(bytes: &[u8]) -> Result<(), String> {
    for record in records(bytes) {
        let (_, opcode, body) = record?;
        check_record(opcode, body)?;
    }
    Ok(())
}

/// A record's body parsed by `mcap`, after [`check_record`] has checked its lengths.
pub fn parse(opcode: u8, body: &[u8]) -> Result<mcap::records::Record<'_>, String> {
    check_record(opcode, body)?;
    mcap::parse_record(opcode, body).map_err(|e| e.to_string())
}

struct Walk<'a> {
    body: &'a [u8],
    at: usize,
}

impl Walk<'_> {
    fn skip(&mut self, n: u64) -> Result<&mut Self, String> {
        let left = (self.body.len() - self.at) as u64;
        if n > left {
            return Err(format!(
                "a field of {n} bytes at byte {} runs past the record's {} bytes",
                self.at,
                self.body.len()
            ));
        }
        self.at += n as usize;
        Ok(self)
    }

    /// The next `N` bytes of a length field.
    fn bytes<const N: usize>(&mut self) -> Result<[u8; N], String> {
        let bytes = self
            .body
            .get(self.at..self.at + N)
            .ok_or("a length cut short")?;
        self.at += N;
        Ok(bytes.try_into().unwrap_or([0; N]))
    }

    fn u32(&mut self) -> Result<u64, String> {
        Ok(u32::from_le_bytes(self.bytes()?) as u64)
    }

    fn u64(&mut self) -> Result<u64, String> {
        Ok(u64::from_le_bytes(self.bytes()?))
    }

    /// A `u32`-prefixed string (or byte array).
    fn string(&mut self) -> Result<&mut Self, String> {
        let len = self.u32()?;
        self.skip(len)
    }

    fn strings(&mut self, n: usize) -> Result<&mut Self, String> {
        for _ in 0..n {
            self.string()?;
        }
        Ok(self)
    }

    fn bytes_u32(&mut self) -> Result<&mut Self, String> {
        self.string()
    }

    fn bytes_u64(&mut self) -> Result<&mut Self, String> {
        let len = self.u64()?;
        self.skip(len)
    }

    /// A `u32` byte length, then `string, string` pairs filling exactly that many bytes.
    fn string_map(&mut self) -> Result<&mut Self, String> {
        let len = self.u32()?;
        let end = self.at as u64 + len;
        if end > self.body.len() as u64 {
            return Err(format!("a map of {len} bytes runs past the record"));
        }
        while (self.at as u64) < end {
            self.string()?.string()?;
        }
        if self.at as u64 != end {
            return Err("a map's entries overrun its length".into());
        }
        Ok(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn string(s: &[u8]) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(s);
        v
    }

    #[test]
    fn accepts_real_records_and_refuses_lengths_past_the_record() {
        // metadata: name, map { "k": "v" }
        let mut map = string(b"k");
        map.extend(string(b"v"));
        let mut body = string(b"lidar-mcap.map");
        body.extend((map.len() as u32).to_le_bytes());
        body.extend(&map);
        check_record(0x0C, &body).unwrap();
        // The same record declaring a 4 GiB name.
        let mut lying = body.clone();
        lying[..4].copy_from_slice(&u32::MAX.to_le_bytes());
        let e = check_record(0x0C, &lying).unwrap_err();
        assert!(e.contains("0x0c") && e.contains("4294967295"), "{e}");
        // A section of two good records, then one cut short.
        let mut section = Vec::new();
        for _ in 0..2 {
            section.push(0x0C);
            section.extend((body.len() as u64).to_le_bytes());
            section.extend(&body);
        }
        check_section(&section).unwrap();
        section.extend([0x0C, 0xff]);
        assert!(check_section(&section).is_err());
        // Messages carry no lengths to check.
        check_record(0x05, &[0; 3]).unwrap();
    }
}
