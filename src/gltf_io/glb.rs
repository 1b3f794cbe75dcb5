//! The glTF container, parsed and written by hand: GLB (binary) or a JSON `.gltf`.
//!
//! Guarantees of [`parse_container`]:
//! - a GLB is accepted only with magic `glTF`, version 2, a header length equal to the
//!   input length, chunk 0 of type JSON, and every chunk inside the input with a length
//!   that is a multiple of 4; the first BIN chunk after it is the binary buffer and any
//!   other chunk type is skipped, as the GLB specification asks;
//! - a JSON `.gltf` is recognised by its first non-whitespace byte being `{` (a UTF-8
//!   byte-order mark is skipped);
//! - no slice is taken without a bounds check, so truncated input is an `Err`, never a
//!   panic.
//!
//! [`glb_prefix`] writes the inverse's start: a 12-byte header, a space-padded JSON chunk and
//! the header of a zero-padded BIN chunk, all little-endian; the buffer is streamed after it.

use super::GltfError;

const MAGIC: &[u8; 4] = b"glTF";
const HEADER_LEN: usize = 12;
const CHUNK_HEADER_LEN: usize = 8;
/// Chunk type `JSON` as a little-endian u32.
const CHUNK_JSON: u32 = 0x4E4F_534A;
/// Chunk type `BIN\0` as a little-endian u32.
const CHUNK_BIN: u32 = 0x004E_4942;

/// The two parts of a glTF asset, borrowed from the input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Container<'a> {
    /// The glTF JSON text.
    pub json: &'a [u8],
    /// The GLB BIN chunk, which is buffer 0 when that buffer has no URI.
    pub bin: Option<&'a [u8]>,
}

/// True when the bytes start like a GLB or a JSON document (used to tell glTF from OBJ).
pub(crate) fn looks_like_gltf(bytes: &[u8]) -> bool {
    bytes.starts_with(MAGIC) || first_non_whitespace(bytes) == Some(b'{')
}

/// Splits the input into its JSON and optional binary chunk.
///
/// # Errors
/// [`GltfError::NotGltf`] when the input is neither GLB nor JSON; the `Glb*` variants for a
/// malformed GLB.
pub(crate) fn parse_container(bytes: &[u8]) -> Result<Container<'_>, GltfError> {
    if bytes.starts_with(MAGIC) {
        parse_glb(bytes)
    } else if first_non_whitespace(bytes) == Some(b'{') {
        Ok(Container { json: bytes, bin: None })
    } else {
        Err(GltfError::NotGltf)
    }
}

fn first_non_whitespace(bytes: &[u8]) -> Option<u8> {
    let body = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    body.iter().copied().find(|b| !b.is_ascii_whitespace())
}

fn read_u32(bytes: &[u8], at: usize) -> Option<u32> {
    let b = bytes.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

fn parse_glb(bytes: &[u8]) -> Result<Container<'_>, GltfError> {
    let actual = bytes.len() as u64;
    let (Some(version), Some(declared)) = (read_u32(bytes, 4), read_u32(bytes, 8)) else {
        return Err(GltfError::GlbLength { declared: HEADER_LEN as u64, actual });
    };
    if version != 2 {
        return Err(GltfError::GlbVersion { version });
    }
    if u64::from(declared) != actual {
        return Err(GltfError::GlbLength { declared: u64::from(declared), actual });
    }
    let mut json = None;
    let mut bin = None;
    let mut offset = HEADER_LEN;
    let mut chunk_idx = 0;
    while offset < bytes.len() {
        let (chunk_type, data) = read_chunk(bytes, offset, chunk_idx)?;
        match (chunk_idx, chunk_type) {
            (0, CHUNK_JSON) => json = Some(data),
            (0, other) => return Err(GltfError::GlbFirstChunkNotJson { chunk_type: other }),
            (_, CHUNK_BIN) if bin.is_none() => bin = Some(data),
            // Unknown chunks (and any BIN chunk after the first) are skipped, per the spec.
            _ => {}
        }
        offset += CHUNK_HEADER_LEN + data.len();
        chunk_idx += 1;
    }
    let json = json.ok_or(GltfError::GlbChunkPastEnd {
        chunk_idx: 0,
        offset: HEADER_LEN as u64,
        needed: CHUNK_HEADER_LEN as u64,
        available: 0,
    })?;
    Ok(Container { json, bin })
}

/// Reads the chunk whose header starts at `offset`; returns its type and data.
fn read_chunk(bytes: &[u8], offset: usize, chunk_idx: usize) -> Result<(u32, &[u8]), GltfError> {
    let remaining = (bytes.len() - offset) as u64;
    let past_end = |needed: u64| GltfError::GlbChunkPastEnd {
        chunk_idx,
        offset: offset as u64,
        needed,
        available: remaining,
    };
    let (Some(length), Some(chunk_type)) = (read_u32(bytes, offset), read_u32(bytes, offset + 4))
    else {
        return Err(past_end(CHUNK_HEADER_LEN as u64));
    };
    let needed = CHUNK_HEADER_LEN as u64 + u64::from(length);
    if needed > remaining {
        return Err(past_end(needed));
    }
    if length % 4 != 0 {
        return Err(GltfError::GlbChunkUnaligned { chunk_idx, length: u64::from(length) });
    }
    let start = offset + CHUNK_HEADER_LEN;
    Ok((chunk_type, &bytes[start..start + length as usize]))
}

/// The bytes of a GLB before its binary buffer: the 12-byte header, the JSON chunk
/// (space-padded) and, when `bin_len > 0`, the BIN chunk's header, for a buffer of
/// `bin_len` bytes zero-padded to a multiple of 4 after it. Answers them and the file's
/// total length; the buffer itself is streamed after them by the caller.
///
/// # Errors
/// [`GltfError::OutputTooLarge`] when the file would not fit the GLB's 32-bit length.
pub(crate) fn glb_prefix(json: &[u8], bin_len: usize) -> Result<(Vec<u8>, u64), GltfError> {
    let json_len = json.len().next_multiple_of(4);
    let padded_bin = bin_len.next_multiple_of(4);
    let bin_total = if bin_len > 0 { CHUNK_HEADER_LEN + padded_bin } else { 0 };
    let total = (HEADER_LEN + CHUNK_HEADER_LEN + json_len) as u64 + bin_total as u64;
    let to_u32 =
        |n: usize| u32::try_from(n).map_err(|_| GltfError::OutputTooLarge { bytes: total });
    let total_u32 = u32::try_from(total).map_err(|_| GltfError::OutputTooLarge { bytes: total })?;

    let mut prefix = Vec::with_capacity(HEADER_LEN + 2 * CHUNK_HEADER_LEN + json_len);
    prefix.extend_from_slice(MAGIC);
    prefix.extend_from_slice(&2u32.to_le_bytes());
    prefix.extend_from_slice(&total_u32.to_le_bytes());
    prefix.extend_from_slice(&to_u32(json_len)?.to_le_bytes());
    prefix.extend_from_slice(&CHUNK_JSON.to_le_bytes());
    prefix.extend_from_slice(json);
    prefix.resize(prefix.len() + json_len - json.len(), b' ');
    if bin_len > 0 {
        prefix.extend_from_slice(&to_u32(padded_bin)?.to_le_bytes());
        prefix.extend_from_slice(&CHUNK_BIN.to_le_bytes());
    }
    Ok((prefix, total))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn glb(chunks: &[(u32, &[u8])]) -> Vec<u8> {
        let mut body = Vec::new();
        for (ty, data) in chunks {
            body.extend_from_slice(&(data.len() as u32).to_le_bytes());
            body.extend_from_slice(&ty.to_le_bytes());
            body.extend_from_slice(data);
        }
        let mut out = b"glTF".to_vec();
        out.extend_from_slice(&2u32.to_le_bytes());
        out.extend_from_slice(&((12 + body.len()) as u32).to_le_bytes());
        out.extend_from_slice(&body);
        out
    }

    #[test]
    fn json_text_is_detected_after_whitespace_and_bom() {
        let c = parse_container(b"\xEF\xBB\xBF  \n{\"asset\":{}}").expect("json");
        assert!(c.bin.is_none());
        assert!(looks_like_gltf(b"\t{"));
        assert!(!looks_like_gltf(b"v 0 0 0\n"));
    }

    #[test]
    fn anything_else_is_not_gltf() {
        assert_eq!(parse_container(b"PK\x03\x04"), Err(GltfError::NotGltf));
        assert_eq!(parse_container(b""), Err(GltfError::NotGltf));
        assert_eq!(
            parse_container(b"junk").map_err(|e| e.to_string()),
            Err("not a glTF file (expected GLB magic or JSON)".into())
        );
    }

    #[test]
    fn glb_with_json_bin_and_unknown_chunk() {
        let bytes =
            glb(&[(CHUNK_JSON, b"{}  "), (0x1234_5678, b"skip"), (CHUNK_BIN, &[1, 2, 3, 4])]);
        let c = parse_container(&bytes).expect("valid glb");
        assert_eq!(c.json, b"{}  ");
        assert_eq!(c.bin, Some(&[1u8, 2, 3, 4][..]));
    }

    #[test]
    fn glb_without_bin_chunk() {
        let bytes = glb(&[(CHUNK_JSON, b"{}  ")]);
        assert_eq!(parse_container(&bytes).expect("valid").bin, None);
    }

    #[test]
    fn wrong_version_is_rejected() {
        let mut bytes = glb(&[(CHUNK_JSON, b"{}  ")]);
        bytes[4] = 1;
        assert_eq!(parse_container(&bytes), Err(GltfError::GlbVersion { version: 1 }));
    }

    #[test]
    fn truncated_glb_reports_both_lengths() {
        let bytes = glb(&[(CHUNK_JSON, b"{}  ")]);
        let err = parse_container(&bytes[..bytes.len() - 2]).expect_err("truncated");
        assert_eq!(err, GltfError::GlbLength { declared: 24, actual: 22 });
        assert_eq!(
            parse_container(b"glTF\x02\0"),
            Err(GltfError::GlbLength { declared: 12, actual: 6 })
        );
    }

    #[test]
    fn chunk_length_past_the_end_is_rejected() {
        let mut bytes = glb(&[(CHUNK_JSON, b"{}  ")]);
        bytes[12] = 200;
        let err = parse_container(&bytes).expect_err("past end");
        assert_eq!(
            err,
            GltfError::GlbChunkPastEnd { chunk_idx: 0, offset: 12, needed: 208, available: 12 }
        );
    }

    #[test]
    fn unaligned_chunk_and_wrong_first_chunk() {
        let bytes = glb(&[(CHUNK_JSON, b"{} ")]);
        assert_eq!(
            parse_container(&bytes),
            Err(GltfError::GlbChunkUnaligned { chunk_idx: 0, length: 3 })
        );
        let bytes = glb(&[(CHUNK_BIN, b"abcd")]);
        assert_eq!(
            parse_container(&bytes),
            Err(GltfError::GlbFirstChunkNotJson { chunk_type: CHUNK_BIN })
        );
    }

    #[test]
    fn header_only_glb_has_no_json_chunk() {
        let bytes = glb(&[]);
        assert!(matches!(
            parse_container(&bytes),
            Err(GltfError::GlbChunkPastEnd { chunk_idx: 0, .. })
        ));
    }

    #[test]
    fn assembled_glb_parses_back() {
        let (mut out, total) = glb_prefix(b"{\"a\":1}", 3).expect("small");
        out.extend_from_slice(&[9, 8, 7, 0]);
        assert_eq!(out.len() as u64, total);
        assert_eq!(out.len() % 4, 0);
        let c = parse_container(&out).expect("round trip");
        assert_eq!(c.json, b"{\"a\":1} ");
        assert_eq!(c.bin, Some(&[9u8, 8, 7, 0][..]));
    }
}
