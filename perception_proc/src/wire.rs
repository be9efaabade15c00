//! A minimal protobuf wire-format reader and writer, enough to edit an ONNX model.
//!
//! Why hand-written: generated protobuf code (prost) drops fields it does not know, and an ONNX
//! model carries many we never look at. Here every field keeps its original bytes, so a message
//! we only append to or filter is rewritten byte-exact except for what we changed.

/// Why a buffer is not valid protobuf.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum WireError {
    /// The buffer ended inside a field.
    #[error("protobuf truncated at byte {0}")]
    Truncated(usize),
    /// A varint ran past 10 bytes.
    #[error("protobuf varint too long at byte {0}")]
    VarintTooLong(usize),
    /// A wire type this reader does not handle (groups are deprecated and unused by ONNX).
    #[error("unsupported protobuf wire type {wire_type} at byte {at}")]
    WireType {
        /// The wire type found.
        wire_type: u8,
        /// Offset of the field key.
        at: usize,
    },
}

/// The value of one field, as the wire carries it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Value<'a> {
    /// Wire type 0.
    Varint(u64),
    /// Wire type 1.
    Fixed64(u64),
    /// Wire type 2: bytes, strings, sub-messages and packed repeated scalars.
    Bytes(&'a [u8]),
    /// Wire type 5.
    Fixed32(u32),
}

/// One field of a message, with the exact bytes it was read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field<'a> {
    /// Field number.
    pub number: u32,
    /// Decoded value.
    pub value: Value<'a>,
    /// Key and value bytes exactly as read, re-emitted untouched by [`write_raw`].
    pub raw: &'a [u8],
}

impl<'a> Field<'a> {
    /// The payload of a length-delimited field.
    pub fn bytes(&self) -> Option<&'a [u8]> {
        match self.value {
            Value::Bytes(b) => Some(b),
            _ => None,
        }
    }

    /// The payload as UTF-8 text (names in ONNX are strings).
    pub fn str(&self) -> Option<&'a str> {
        self.bytes().and_then(|b| std::str::from_utf8(b).ok())
    }
}

fn read_varint(buf: &[u8], pos: &mut usize) -> Result<u64, WireError> {
    let start = *pos;
    let mut value = 0u64;
    for shift in 0..10 {
        let byte = *buf.get(*pos).ok_or(WireError::Truncated(start))?;
        *pos += 1;
        value |= u64::from(byte & 0x7f) << (7 * shift);
        if byte & 0x80 == 0 {
            return Ok(value);
        }
    }
    Err(WireError::VarintTooLong(start))
}

fn take<'a>(buf: &'a [u8], pos: &mut usize, n: usize) -> Result<&'a [u8], WireError> {
    let end = pos.checked_add(n).filter(|&e| e <= buf.len());
    let end = end.ok_or(WireError::Truncated(*pos))?;
    let out = &buf[*pos..end];
    *pos = end;
    Ok(out)
}

/// Splits a message into its fields, in wire order.
pub fn parse(buf: &[u8]) -> Result<Vec<Field<'_>>, WireError> {
    let mut fields = Vec::new();
    let mut pos = 0;
    while pos < buf.len() {
        let start = pos;
        let key = read_varint(buf, &mut pos)?;
        let wire_type = (key & 7) as u8;
        let value = match wire_type {
            0 => Value::Varint(read_varint(buf, &mut pos)?),
            1 => Value::Fixed64(u64::from_le_bytes(
                take(buf, &mut pos, 8)?.try_into().expect("8 bytes"),
            )),
            2 => {
                let len = read_varint(buf, &mut pos)?;
                let len = usize::try_from(len).map_err(|_| WireError::Truncated(pos))?;
                Value::Bytes(take(buf, &mut pos, len)?)
            }
            5 => Value::Fixed32(u32::from_le_bytes(
                take(buf, &mut pos, 4)?.try_into().expect("4 bytes"),
            )),
            _ => {
                return Err(WireError::WireType {
                    wire_type,
                    at: start,
                });
            }
        };
        fields.push(Field {
            number: (key >> 3) as u32,
            value,
            raw: &buf[start..pos],
        });
    }
    Ok(fields)
}

/// Appends a varint.
pub fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// Appends a varint field.
pub fn put_varint_field(out: &mut Vec<u8>, number: u32, v: u64) {
    put_varint(out, u64::from(number) << 3);
    put_varint(out, v);
}

/// Appends a length-delimited field (bytes, string or sub-message).
pub fn put_bytes_field(out: &mut Vec<u8>, number: u32, bytes: &[u8]) {
    put_varint(out, (u64::from(number) << 3) | 2);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// Appends a field exactly as it was read.
pub fn write_raw(out: &mut Vec<u8>, field: &Field<'_>) {
    out.extend_from_slice(field.raw);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varint_round_trip_edges() {
        for v in [0u64, 1, 127, 128, 300, u32::MAX as u64, u64::MAX] {
            let mut buf = Vec::new();
            put_varint(&mut buf, v);
            let mut pos = 0;
            assert_eq!(read_varint(&buf, &mut pos).unwrap(), v);
            assert_eq!(pos, buf.len());
        }
        let mut buf = Vec::new();
        put_varint(&mut buf, 300);
        assert_eq!(buf, [0xac, 0x02], "the protobuf spec's own example");
    }

    #[test]
    fn parse_keeps_every_field_byte_exact() {
        // A non-canonical (padded) varint must survive a rewrite untouched.
        let mut msg = vec![0x08, 0x96, 0x81, 0x00]; // field 1 varint 150, padded to 3 bytes
        put_bytes_field(&mut msg, 2, b"hello");
        msg.extend_from_slice(&[0x1d, 1, 2, 3, 4]); // field 3 fixed32
        msg.extend_from_slice(&[0x21, 1, 2, 3, 4, 5, 6, 7, 8]); // field 4 fixed64
        let fields = parse(&msg).unwrap();
        assert_eq!(fields.len(), 4);
        assert_eq!(fields[0].value, Value::Varint(150));
        assert_eq!(fields[1].str(), Some("hello"));
        assert_eq!(fields[2].value, Value::Fixed32(0x04030201));
        assert_eq!(fields[3].number, 4);
        let mut out = Vec::new();
        fields.iter().for_each(|f| write_raw(&mut out, f));
        assert_eq!(out, msg);
    }

    #[test]
    fn nested_messages_parse() {
        let mut inner = Vec::new();
        put_varint_field(&mut inner, 1, 7);
        let mut outer = Vec::new();
        put_bytes_field(&mut outer, 5, &inner);
        let f = parse(&outer).unwrap();
        let sub = parse(f[0].bytes().unwrap()).unwrap();
        assert_eq!(sub[0].value, Value::Varint(7));
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        assert_eq!(parse(&[0x0a, 0x05, 1, 2]), Err(WireError::Truncated(2)));
        assert_eq!(parse(&[0x08]), Err(WireError::Truncated(1)));
        assert!(matches!(
            parse(&[0x0b]),
            Err(WireError::WireType { wire_type: 3, .. })
        ));
        let mut long = vec![0x08];
        long.extend([0xff; 11]);
        assert_eq!(parse(&long).unwrap_err(), WireError::VarintTooLong(1));
    }
}
