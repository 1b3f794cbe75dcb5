//! The binary buffer of a GLB being written, with its buffer views and accessors.
//!
//! Guarantees: little-endian data; every buffer view starts on a 4-byte boundary and is
//! used by exactly one accessor, so no `byteStride` is needed; vertex data views carry
//! target ARRAY_BUFFER and index views ELEMENT_ARRAY_BUFFER; `min`/`max` are the exact
//! `f32` bounds of the data, written as the `f64` of each `f32` so that a reader
//! compares equal values.
//!
//! The big arrays (a skin's morph targets: 1.5 GB of a film-resolution output) are not
//! held: [`BinWriter::deferred_vec3_batch`] describes them and checks them, and
//! [`write_vec3s`] encodes them window by window straight into the output after the rest
//! of the buffer, so a GLB is streamed to its file without a copy of it in memory.

use std::io::Write;

use rayon::prelude::*;
use serde_json::{Value, json};

/// `bufferView.target` for vertex attributes.
pub(crate) const ARRAY_BUFFER: u32 = 34962;
/// `bufferView.target` for indices.
pub(crate) const ELEMENT_ARRAY_BUFFER: u32 = 34963;

const FLOAT: u32 = 5126;
const UNSIGNED_BYTE: u32 = 5121;
const UNSIGNED_SHORT: u32 = 5123;
const UNSIGNED_INT: u32 = 5125;

/// The accessor type name for a number of components.
pub(crate) fn type_name(components: usize) -> &'static str {
    match components {
        1 => "SCALAR",
        2 => "VEC2",
        3 => "VEC3",
        4 => "VEC4",
        _ => "MAT4",
    }
}

/// Builds the BIN chunk and the JSON arrays that describe it.
///
/// The buffer is allocated zeroed up front at the estimated size (`vec![0u8; n]` asks the
/// allocator for zeroed memory, which the kernel hands out as untouched pages), and
/// `len` counts the bytes written so far. A view's bytes are then filled where they lie,
/// in parallel for the big ones, and each page is first touched by the thread that fills
/// it: growing a `Vec` with `resize` would instead zero every new page on one thread
/// before the fill writes it again (at film resolution, 1.5 GB zeroed twice).
#[derive(Debug, Default)]
pub(crate) struct BinWriter {
    bin: Vec<u8>,
    len: usize,
    /// Bytes of the deferred arrays, which follow the buffer's held bytes.
    tail: usize,
    /// Each deferred view's index and its byte offset within the tail.
    deferred: Vec<(usize, usize)>,
    pub views: Vec<Value>,
    pub accessors: Vec<Value>,
}

/// A finished [`BinWriter`]: the held bytes (the buffer's start), then `tail` bytes that
/// the caller streams after them, in the order their arrays were deferred.
#[derive(Debug)]
pub(crate) struct FinishedBin {
    pub head: Vec<u8>,
    pub tail: usize,
    pub views: Vec<Value>,
    pub accessors: Vec<Value>,
}

impl FinishedBin {
    /// The whole buffer's length (a multiple of 4).
    pub fn len(&self) -> usize {
        self.head.len() + self.tail
    }
}

impl BinWriter {
    /// A writer whose buffer holds `bytes` before it has to grow.
    pub fn with_capacity(bytes: usize) -> Self {
        Self { bin: vec![0; bytes], ..Self::default() }
    }

    /// The held bytes and the views and accessors of all data, each deferred view placed
    /// after the held bytes.
    pub fn finish(mut self) -> FinishedBin {
        self.bin.truncate(self.len);
        for &(view, offset) in &self.deferred {
            self.views[view]["byteOffset"] = json!(self.len + offset);
        }
        FinishedBin {
            head: self.bin,
            tail: self.tail,
            views: self.views,
            accessors: self.accessors,
        }
    }

    /// A buffer view of `length` bytes that `fill` writes (they start zeroed).
    fn view_with(
        &mut self,
        length: usize,
        fill: impl FnOnce(&mut [u8]),
        target: Option<u32>,
    ) -> usize {
        let offset = self.len;
        let end = offset + length.next_multiple_of(4);
        if self.bin.len() < end {
            // Past the estimate: grow by half (the new bytes are zeroed, on this thread).
            self.bin.resize(end.max(self.bin.len() + self.bin.len() / 2), 0);
        }
        fill(&mut self.bin[offset..offset + length]);
        self.len = end;
        let mut view = json!({"buffer": 0, "byteOffset": offset, "byteLength": length});
        if let Some(target) = target {
            view["target"] = json!(target);
        }
        self.views.push(view);
        self.views.len() - 1
    }

    fn accessor(&mut self, accessor: Value) -> usize {
        self.accessors.push(accessor);
        self.accessors.len() - 1
    }

    /// Float data, `components` per element (16 for MAT4); with `bounds`, `min`/`max`.
    pub fn floats(
        &mut self,
        values: &[f32],
        components: usize,
        target: Option<u32>,
        bounds: bool,
    ) -> usize {
        let view =
            self.view_with(values.len() * 4, |out| put_le(out, values, f32::to_le_bytes), target);
        let mut accessor = json!({
            "bufferView": view,
            "componentType": FLOAT,
            "count": values.len() / components,
            "type": type_name(components),
        });
        if bounds {
            let (min, max) = bounds_of(values, components);
            accessor["min"] = json!(min);
            accessor["max"] = json!(max);
        }
        self.accessor(accessor)
    }

    /// Several VEC3 float arrays `(values, bounds)`, described (views and accessors in
    /// order, as consecutive arrays) but not held: their bytes follow the held buffer, and
    /// the caller streams them with [`write_vec3s`] and the same `map`. Their bounds and
    /// finiteness are measured here, in parallel across the arrays as well as within each
    /// (an 11k skin's 53 morph targets are one chunk each). `map(k, value)` gives the
    /// floats of a value of array `k`. Answers each array's accessor and whether all its
    /// values are finite.
    pub fn deferred_vec3_batch<T: Sync>(
        &mut self,
        arrays: &[(&[T], bool)],
        map: impl Fn(usize, &T) -> [f32; 3] + Sync,
        target: Option<u32>,
    ) -> Vec<(usize, bool)> {
        let extents: Vec<Extent> = arrays
            .par_iter()
            .enumerate()
            .map(|(k, (values, _))| extent_of(values, |v| map(k, v)))
            .collect();
        let mut answers = Vec::with_capacity(arrays.len());
        for ((values, bounds), extent) in arrays.iter().zip(extents) {
            // 12 bytes per value keeps every view on a 4-byte boundary without padding.
            let length = values.len() * 12;
            // The offset is known once the held bytes are: see `finish`.
            let mut view = json!({"buffer": 0, "byteOffset": 0, "byteLength": length});
            if let Some(target) = target {
                view["target"] = json!(target);
            }
            self.views.push(view);
            self.deferred.push((self.views.len() - 1, self.tail));
            self.tail += length;
            let mut accessor = json!({
                "bufferView": self.views.len() - 1,
                "componentType": FLOAT,
                "count": values.len(),
                "type": "VEC3",
            });
            if *bounds {
                accessor["min"] = json!(extent.min.map(f64::from));
                accessor["max"] = json!(extent.max.map(f64::from));
            }
            answers.push((self.accessor(accessor), extent.finite));
        }
        answers
    }

    /// Triangle or primitive indices as UNSIGNED_INT.
    pub fn indices(&mut self, values: &[u32]) -> usize {
        let view = self.view_with(
            values.len() * 4,
            |out| put_le(out, values, u32::to_le_bytes),
            Some(ELEMENT_ARRAY_BUFFER),
        );
        self.accessor(json!({
            "bufferView": view,
            "componentType": UNSIGNED_INT,
            "count": values.len(),
            "type": "SCALAR",
        }))
    }

    /// JOINTS_n data (VEC4), as UNSIGNED_BYTE when every index fits, else UNSIGNED_SHORT.
    pub fn joints(&mut self, values: &[u16], n_joints: usize) -> usize {
        let (view, component_type) = if n_joints <= 256 {
            let fill = |out: &mut [u8]| {
                for (o, &j) in out.iter_mut().zip(values) {
                    *o = j as u8;
                }
            };
            (self.view_with(values.len(), fill, Some(ARRAY_BUFFER)), UNSIGNED_BYTE)
        } else {
            let fill = |out: &mut [u8]| put_le(out, values, u16::to_le_bytes);
            (self.view_with(values.len() * 2, fill, Some(ARRAY_BUFFER)), UNSIGNED_SHORT)
        };
        self.accessor(json!({
            "bufferView": view,
            "componentType": component_type,
            "count": values.len() / 4,
            "type": "VEC4",
        }))
    }
}

/// Elements per parallel chunk of [`extent_of`] and [`write_vec3s`].
const VEC3_CHUNK: usize = 16 * 1024;

/// Bytes [`write_vec3s`] encodes before each write: large enough that the arrays of an
/// 11k skin's shapes go in one parallel batch, small enough not to matter beside them.
const WINDOW_BYTES: usize = 12 * VEC3_CHUNK * 128;

/// The bounds and finiteness of `map(value)` over `values`, in parallel chunks.
fn extent_of<T: Sync>(values: &[T], map: impl Fn(&T) -> [f32; 3] + Sync) -> Extent {
    values
        .par_chunks(VEC3_CHUNK)
        .map(|chunk| {
            let mut extent = Extent::EMPTY;
            for value in chunk {
                extent.add(&map(value));
            }
            extent
        })
        .reduce(|| Extent::EMPTY, Extent::merge)
}

/// Writes `map(k, value)` of every value of `arrays`, array after array, as
/// little-endian `f32` triples: the bytes [`BinWriter::deferred_vec3_batch`] described.
/// The values are encoded a window at a time, each window's pieces (parts of one array
/// or whole small arrays) in parallel, into one of two reused buffers while the other is
/// written: the output is never held whole, and the sink's copy overlaps the encoding.
/// Answers the bytes written.
///
/// # Errors
/// The sink's.
pub(crate) fn write_vec3s<T: Sync, W: Write + Send + ?Sized>(
    out: &mut W,
    arrays: &[&[T]],
    map: impl Fn(usize, &T) -> [f32; 3] + Sync,
) -> std::io::Result<usize> {
    let windows = windows(arrays, WINDOW_BYTES / 12);
    let Some((first, rest)) = windows.split_first() else {
        return Ok(0);
    };
    // Every window but the last is full, so the first is the largest.
    let largest = first.iter().map(|p| p.len * 12).sum::<usize>();
    let (mut ready, mut spare) = (vec![0u8; largest], vec![0u8; largest]);
    let mut used = fill_window(&mut ready, first, arrays, &map);
    let mut written = 0;
    for window in rest {
        let (wrote, next) = rayon::join(
            || out.write_all(&ready[..used]),
            || fill_window(&mut spare, window, arrays, &map),
        );
        wrote?;
        written += used;
        std::mem::swap(&mut ready, &mut spare);
        used = next;
    }
    out.write_all(&ready[..used])?;
    Ok(written + used)
}

/// A run of `len` values of array `k` from `start`.
#[derive(Clone, Copy)]
struct Piece {
    k: usize,
    start: usize,
    len: usize,
}

/// The arrays' values cut into windows of at most `per_window` values each, in order.
fn windows<T>(arrays: &[&[T]], per_window: usize) -> Vec<Vec<Piece>> {
    let mut windows = Vec::new();
    let mut window = Vec::new();
    let mut room = per_window;
    for (k, values) in arrays.iter().enumerate() {
        let mut start = 0;
        while start < values.len() {
            let len = (values.len() - start).min(room);
            window.push(Piece { k, start, len });
            (start, room) = (start + len, room - len);
            if room == 0 {
                windows.push(std::mem::take(&mut window));
                room = per_window;
            }
        }
    }
    if !window.is_empty() {
        windows.push(window);
    }
    windows
}

/// Encodes a window's pieces one after the other at the start of `buffer`, in
/// parallel; answers the bytes used.
fn fill_window<T: Sync>(
    buffer: &mut [u8],
    window: &[Piece],
    arrays: &[&[T]],
    map: &(impl Fn(usize, &T) -> [f32; 3] + Sync),
) -> usize {
    let used: usize = window.iter().map(|p| p.len * 12).sum();
    let mut rest = &mut buffer[..used];
    let mut regions = Vec::with_capacity(window.len());
    for piece in window {
        let (region, tail) = std::mem::take(&mut rest).split_at_mut(piece.len * 12);
        regions.push(region);
        rest = tail;
    }
    regions.into_par_iter().zip(window).for_each(|(region, piece)| {
        let values = &arrays[piece.k][piece.start..piece.start + piece.len];
        region.par_chunks_mut(12 * VEC3_CHUNK).zip(values.par_chunks(VEC3_CHUNK)).for_each(
            |(bytes, chunk)| {
                for (o, value) in bytes.chunks_exact_mut(12).zip(chunk) {
                    put_le(o, &map(piece.k, value), f32::to_le_bytes);
                }
            },
        );
    });
    used
}

/// Bounds and finiteness of VEC3 data.
#[derive(Clone, Copy)]
struct Extent {
    min: [f32; 3],
    max: [f32; 3],
    finite: bool,
}

impl Extent {
    const EMPTY: Self = Self { min: [f32::INFINITY; 3], max: [f32::NEG_INFINITY; 3], finite: true };

    fn add(&mut self, v: &[f32; 3]) {
        for (c, &x) in v.iter().enumerate() {
            self.min[c] = self.min[c].min(x);
            self.max[c] = self.max[c].max(x);
            self.finite &= x.is_finite();
        }
    }

    fn merge(a: Self, b: Self) -> Self {
        let mut out = a;
        for c in 0..3 {
            out.min[c] = a.min[c].min(b.min[c]);
            out.max[c] = a.max[c].max(b.max[c]);
        }
        out.finite = a.finite && b.finite;
        out
    }
}

/// Writes each value's `N` little-endian bytes one after the other.
fn put_le<const N: usize, T: Copy>(out: &mut [u8], values: &[T], bytes: impl Fn(T) -> [u8; N]) {
    for (o, &v) in out.chunks_exact_mut(N).zip(values) {
        o.copy_from_slice(&bytes(v));
    }
}

/// Per-component `min` and `max`, as the `f64` of each `f32`.
fn bounds_of(values: &[f32], components: usize) -> (Vec<f64>, Vec<f64>) {
    let mut min = vec![f32::INFINITY; components];
    let mut max = vec![f32::NEG_INFINITY; components];
    for element in values.chunks_exact(components) {
        for (c, &v) in element.iter().enumerate() {
            min[c] = min[c].min(v);
            max[c] = max[c].max(v);
        }
    }
    (min.into_iter().map(f64::from).collect(), max.into_iter().map(f64::from).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn views_are_aligned_and_bounds_exact() {
        let mut w = BinWriter::default();
        let joints = w.joints(&[1, 2, 3, 4, 5, 6, 7, 8], 3);
        let pos = w.floats(&[0.1, -2.0, 3.0, 0.5, 2.0, -3.0], 3, Some(ARRAY_BUFFER), true);
        assert_eq!((joints, pos), (0, 1));
        assert_eq!(w.views[1]["byteOffset"], 8);
        assert_eq!(w.accessors[1]["min"], json!([f64::from(0.1f32), -2.0, -3.0]));
        assert_eq!(w.accessors[1]["max"], json!([0.5, 2.0, 3.0]));
        assert_eq!(w.accessors[0]["componentType"], UNSIGNED_BYTE);
        let done = w.finish();
        assert_eq!((done.head.len(), done.tail, done.len()), (8 + 24, 0, 8 + 24));
    }

    #[test]
    fn deferred_arrays_follow_the_held_bytes_and_stream_as_described() {
        let a = [[1.0, -2.0, 3.0], [0.5, 4.0, -1.0]];
        let b = [[7.0, 8.0, 9.0], [f32::NAN, 0.0, 0.0], [1.0, 1.0, 1.0]];
        let negated = |k: usize, v: &[f32; 3]| if k == 1 { v.map(|x| -x) } else { *v };
        let mut w = BinWriter::with_capacity(4);
        w.joints(&[1, 2, 3, 4], 3);
        let answers = w.deferred_vec3_batch(&[(&a, true), (&b, false)], negated, Some(1));
        // Held data described after the deferred arrays still comes first in the buffer.
        let indices = w.indices(&[0, 1, 2]);
        assert_eq!(answers, vec![(1, true), (2, false)]);
        assert_eq!(indices, 3);
        let done = w.finish();
        assert_eq!(done.head.len(), 4 + 12);
        assert_eq!(done.tail, 24 + 36);
        assert_eq!(done.views[3]["byteOffset"], 4);
        assert_eq!(done.views[1]["byteOffset"], 16);
        assert_eq!(done.views[2]["byteOffset"], 16 + 24);
        assert_eq!(done.accessors[1]["min"], json!([0.5, -2.0, -1.0]));
        assert!(done.accessors[2].get("min").is_none());
        let mut streamed = Vec::new();
        let n = write_vec3s(&mut streamed, &[&a[..], &b[..]], negated).expect("in memory");
        assert_eq!(n, done.tail);
        assert_eq!(streamed[..4], 1.0f32.to_le_bytes());
        assert_eq!(streamed[24..28], (-7.0f32).to_le_bytes());
        // NaN ≠ NaN: compare the bytes, not the floats.
        assert_eq!(streamed[36..40], (-f32::NAN).to_le_bytes());
    }

    #[test]
    fn streaming_splits_arrays_across_windows_without_changing_the_bytes() {
        let big: Vec<[f32; 3]> =
            (0..WINDOW_BYTES / 12 + 1000).map(|i| [i as f32, -(i as f32), 0.5]).collect();
        let small = [[3.0f32, 2.0, 1.0]];
        let empty: [[f32; 3]; 0] = [];
        let arrays = [&small[..], &big[..], &empty[..], &small[..]];
        let mut streamed = Vec::new();
        let n = write_vec3s(&mut streamed, &arrays, |_, v| *v).expect("in memory");
        let expected: Vec<u8> = arrays
            .iter()
            .flat_map(|a| a.iter())
            .flat_map(|v| v.iter().flat_map(|x| x.to_le_bytes()))
            .collect();
        assert_eq!(n, expected.len());
        assert!(streamed == expected, "the streamed bytes differ");
        assert_eq!(write_vec3s(&mut Vec::new(), &[&empty[..]], |_, v| *v).expect("empty"), 0);
    }
}
