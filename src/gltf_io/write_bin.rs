//! The binary buffer of a GLB being written, with its buffer views and accessors.
//!
//! Guarantees: little-endian data; every buffer view starts on a 4-byte boundary and is
//! used by exactly one accessor, so no `byteStride` is needed; vertex data views carry
//! target ARRAY_BUFFER, index views ELEMENT_ARRAY_BUFFER and the views of sparse
//! accessors none; `min`/`max` are the exact `f32` bounds of the data (zeros included for
//! a sparse accessor), written as the `f64` of each `f32` so that a reader compares equal
//! values.
//!
//! The big arrays (a skin's morph targets: 1.5 GB of a film-resolution output) are not
//! held: [`BinWriter::deferred_vec3_batch`] describes them and checks them, and
//! [`write_vec3s`] encodes them window by window straight into the output after the rest
//! of the buffer, so a GLB is streamed to its file without a copy of it in memory. A morph
//! target that moves part of a face is mostly zeros, so it is written sparse when that is
//! smaller: the values a reader decodes are the same, bit for bit up to the sign of zero.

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
    /// How the deferred arrays are laid out in the tail, in order.
    plan: TailPlan,
    pub views: Vec<Value>,
    pub accessors: Vec<Value>,
}

/// A finished [`BinWriter`]: the held bytes (the buffer's start), then `tail` bytes that
/// the caller streams after them, in the order their arrays were deferred.
#[derive(Debug)]
pub(crate) struct FinishedBin {
    pub head: Vec<u8>,
    pub tail: usize,
    pub plan: TailPlan,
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
            plan: self.plan,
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
    /// the caller streams them with [`write_vec3s`], the same `map` and the finished
    /// buffer's [`TailPlan`]. Their bounds, finiteness and zero elements are measured here,
    /// in parallel across the arrays as well as within each (an 11k skin's 53 morph
    /// targets are one chunk each). `map(k, value)` gives the floats of a value of array
    /// `k`, and must take `T::default()` (zero) to `[0, 0, 0]`, as every linear map does.
    /// Answers each array's accessor and whether all its values are finite.
    ///
    /// With [`Storage::SparseWhenSmaller`] an array is written as a sparse accessor over
    /// zeros (glTF 2.0 §3.6.2.3) when that takes fewer bytes: only its elements that are
    /// not zero, after their indices (an array of zeros stores its first). Either way a
    /// reader decodes the same values, and zeros are never mapped.
    pub fn deferred_vec3_batch<T: Sync + PartialEq + Default>(
        &mut self,
        arrays: &[(&[T], bool)],
        map: impl Fn(usize, &T) -> [f32; 3] + Sync,
        target: Option<u32>,
        storage: Storage,
    ) -> Vec<(usize, bool)> {
        let surveys: Vec<Survey> = arrays
            .par_iter()
            .enumerate()
            .map(|(k, (values, _))| survey(values, |v| map(k, v)))
            .collect();
        let mut answers = Vec::with_capacity(arrays.len());
        for ((values, bounds), survey) in arrays.iter().zip(surveys) {
            let layout = Layout::choose(values.len(), survey.nonzero, storage);
            let mut accessor = json!({
                "componentType": FLOAT,
                "count": values.len(),
                "type": "VEC3",
            });
            match &layout {
                // 12 bytes per value keeps every view on a 4-byte boundary without padding.
                Layout::Dense => {
                    accessor["bufferView"] = json!(self.deferred_view(values.len() * 12, target));
                }
                Layout::Sparse { .. } | Layout::Zeros { .. } => {
                    let (count, index_bytes) = layout.stored();
                    // Sparse views carry no target: they are not vertex data as they stand.
                    let indices = self.deferred_view(count * index_bytes, None);
                    self.tail = self.tail.next_multiple_of(4);
                    let values = self.deferred_view(count * 12, None);
                    accessor["sparse"] = json!({
                        "count": count,
                        "indices": {"bufferView": indices, "componentType": index_type(index_bytes)},
                        "values": {"bufferView": values},
                    });
                }
            }
            if *bounds {
                accessor["min"] = json!(survey.extent.min.map(f64::from));
                accessor["max"] = json!(survey.extent.max.map(f64::from));
            }
            self.plan.arrays.push(layout);
            answers.push((self.accessor(accessor), survey.extent.finite));
        }
        answers
    }

    /// A view of `length` bytes at the end of the tail; its offset is known once the held
    /// bytes are (see `finish`).
    fn deferred_view(&mut self, length: usize, target: Option<u32>) -> usize {
        let mut view = json!({"buffer": 0, "byteOffset": 0, "byteLength": length});
        if let Some(target) = target {
            view["target"] = json!(target);
        }
        self.views.push(view);
        self.deferred.push((self.views.len() - 1, self.tail));
        self.tail += length;
        self.views.len() - 1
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

/// Whether [`BinWriter::deferred_vec3_batch`] may write arrays as sparse accessors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Storage {
    Dense,
    SparseWhenSmaller,
}

/// How one deferred array's elements lie in the tail.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Layout {
    /// Every element, 12 bytes each.
    Dense,
    /// The indices of the elements that are not zero (`index_bytes` each), padding to a
    /// 4-byte boundary, then those elements; `per_chunk` counts them per
    /// [`VEC3_CHUNK`] elements, so that chunks can be encoded in parallel in place.
    Sparse { index_bytes: usize, per_chunk: Vec<usize> },
    /// Every element is zero: a sparse accessor that stores one, the first, as zero. glTF
    /// lets an accessor with neither data nor `sparse` stand for zeros, but the `gltf`
    /// crate's validation (this project's reader, and any built on that crate) refuses it
    /// ("accessors[i].bufferView: required value missing"), and `sparse.count` must be ≥ 1.
    Zeros { index_bytes: usize },
}

impl Layout {
    /// The smaller of the storages `storage` allows, for `len` elements of which
    /// `nonzero` (per chunk) are not zero; dense on a tie, which every reader handles.
    fn choose(len: usize, nonzero: Vec<usize>, storage: Storage) -> Self {
        let count: usize = nonzero.iter().sum();
        if storage == Storage::Dense || len == 0 {
            return Self::Dense;
        }
        let index_bytes = index_bytes_for(len);
        let sparse = if count == 0 {
            Self::Zeros { index_bytes }
        } else {
            Self::Sparse { index_bytes, per_chunk: nonzero }
        };
        let (stored, _) = sparse.stored();
        let sparse_bytes = (stored * index_bytes).next_multiple_of(4) + stored * 12;
        if sparse_bytes < len * 12 { sparse } else { Self::Dense }
    }

    /// A sparse layout's stored elements and index size (dense: `(0, 0)`).
    fn stored(&self) -> (usize, usize) {
        match self {
            Layout::Dense => (0, 0),
            Layout::Sparse { index_bytes, per_chunk } => (per_chunk.iter().sum(), *index_bytes),
            Layout::Zeros { index_bytes } => (1, *index_bytes),
        }
    }
}

/// The layouts of a buffer's deferred arrays, in order: what [`write_vec3s`] streams.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub(crate) struct TailPlan {
    arrays: Vec<Layout>,
}

/// The smallest index type that holds every index below `len`: 1, 2 or 4 bytes.
fn index_bytes_for(len: usize) -> usize {
    if len <= 1 << 8 {
        1
    } else if len <= 1 << 16 {
        2
    } else {
        4
    }
}

/// The glTF component type of `bytes`-byte indices.
fn index_type(bytes: usize) -> u32 {
    match bytes {
        1 => UNSIGNED_BYTE,
        2 => UNSIGNED_SHORT,
        _ => UNSIGNED_INT,
    }
}

/// Elements per parallel chunk of [`survey`] and [`write_vec3s`].
const VEC3_CHUNK: usize = 16 * 1024;

/// Bytes [`write_vec3s`] encodes before each write: large enough that the arrays of an
/// 11k skin's shapes go in one parallel batch, small enough not to matter beside them.
const WINDOW_BYTES: usize = 12 * VEC3_CHUNK * 128;

/// What [`BinWriter::deferred_vec3_batch`] measures of one array.
struct Survey {
    extent: Extent,
    /// Elements that are not zero, per chunk of [`VEC3_CHUNK`].
    nonzero: Vec<usize>,
}

/// An element a sparse accessor must store: one that is not `T::default()` (zero; for
/// floats `-0.0` counts as zero, it decodes equal). Decided on the input, so that
/// neither the survey nor the stream maps a zero.
fn is_stored<T: PartialEq + Default>(value: &T) -> bool {
    *value != T::default()
}

/// The bounds, finiteness and nonzero counts of `map(value)` over `values`, in parallel
/// chunks. `map` must take zero to `[0, 0, 0]` (every linear map does).
fn survey<T: Sync + PartialEq + Default>(
    values: &[T],
    map: impl Fn(&T) -> [f32; 3] + Sync,
) -> Survey {
    let chunks: Vec<(Extent, usize)> = values
        .par_chunks(VEC3_CHUNK)
        .map(|chunk| {
            let mut extent = Extent::EMPTY;
            let mut nonzero = 0;
            for value in chunk.iter().filter(|v| is_stored(*v)) {
                extent.add(&map(value));
                nonzero += 1;
            }
            if nonzero < chunk.len() {
                extent.add(&[0.0; 3]);
            }
            (extent, nonzero)
        })
        .collect();
    Survey {
        extent: chunks.iter().map(|c| c.0).fold(Extent::EMPTY, Extent::merge),
        nonzero: chunks.into_iter().map(|c| c.1).collect(),
    }
}

/// Writes `map(k, value)` of the arrays, array after array, as `plan` lays them out
/// (little-endian `f32` triples and index integers): the bytes
/// [`BinWriter::deferred_vec3_batch`] described. The pieces (a chunk of an array's
/// elements or of its sparse indices or values) are encoded a window at a time, in
/// parallel, into one of two reused buffers while the other is written: the output is
/// never held whole, and the sink's copy overlaps the encoding. Answers the bytes
/// written.
///
/// # Errors
/// The sink's; a plan that does not fit the arrays is `InvalidInput`.
pub(crate) fn write_vec3s<T: Sync + PartialEq + Default, W: Write + Send + ?Sized>(
    out: &mut W,
    arrays: &[&[T]],
    plan: &TailPlan,
    map: impl Fn(usize, &T) -> [f32; 3] + Sync,
) -> std::io::Result<usize> {
    if plan.arrays.len() != arrays.len() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("{} arrays to stream where {} were described", arrays.len(), plan.arrays.len()),
        ));
    }
    let windows = windows(&pieces(arrays, plan), WINDOW_BYTES);
    let Some((first, rest)) = windows.split_first() else {
        return Ok(0);
    };
    let largest = windows.iter().map(|w| w.iter().map(|p| p.bytes).sum::<usize>()).max();
    let largest = largest.unwrap_or(0);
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

/// What a [`Piece`] holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Part {
    /// Every element of the chunk.
    Dense,
    /// The indices (of `bytes` bytes each) of the chunk's stored elements.
    Indices(usize),
    /// The chunk's stored elements.
    Values,
    /// Zero bytes that align what follows.
    Padding,
}

/// `bytes` bytes of the tail: one part of chunk `chunk` of array `k`.
#[derive(Clone, Copy, Debug)]
struct Piece {
    k: usize,
    chunk: usize,
    part: Part,
    bytes: usize,
}

/// The pieces of the tail in order, empty ones left out.
fn pieces<T>(arrays: &[&[T]], plan: &TailPlan) -> Vec<Piece> {
    let mut pieces = Vec::new();
    for (k, (values, layout)) in arrays.iter().zip(&plan.arrays).enumerate() {
        let chunks = values.len().div_ceil(VEC3_CHUNK);
        match layout {
            Layout::Dense => pieces.extend((0..chunks).map(|chunk| {
                let len = (values.len() - chunk * VEC3_CHUNK).min(VEC3_CHUNK);
                Piece { k, chunk, part: Part::Dense, bytes: len * 12 }
            })),
            Layout::Sparse { index_bytes, per_chunk } => {
                let part = Part::Indices(*index_bytes);
                let stored = || per_chunk.iter().enumerate();
                let bytes = |n: usize| n * index_bytes;
                pieces.extend(stored().map(|(chunk, &n)| Piece {
                    k,
                    chunk,
                    part,
                    bytes: bytes(n),
                }));
                let count: usize = per_chunk.iter().sum();
                let padding = bytes(count).next_multiple_of(4) - bytes(count);
                pieces.push(Piece { k, chunk: 0, part: Part::Padding, bytes: padding });
                let part = Part::Values;
                pieces.extend(stored().map(|(chunk, &n)| Piece { k, chunk, part, bytes: n * 12 }));
            }
            // Index 0, padding and the value [0, 0, 0]: zero bytes.
            Layout::Zeros { .. } => {
                pieces.push(Piece { k, chunk: 0, part: Part::Padding, bytes: 16 })
            }
        }
    }
    pieces.retain(|p| p.bytes > 0);
    pieces
}

/// The pieces grouped into windows of at most `per_window` bytes each (or one piece, when
/// it is larger), in order.
fn windows(pieces: &[Piece], per_window: usize) -> Vec<Vec<Piece>> {
    let mut windows: Vec<Vec<Piece>> = Vec::new();
    let mut room = 0;
    for piece in pieces {
        match windows.last_mut() {
            Some(window) if piece.bytes <= room => window.push(*piece),
            _ => {
                windows.push(vec![*piece]);
                room = per_window;
            }
        }
        room = room.saturating_sub(piece.bytes);
    }
    windows
}

/// Encodes a window's pieces one after the other at the start of `buffer`, in
/// parallel; answers the bytes used.
fn fill_window<T: Sync + PartialEq + Default>(
    buffer: &mut [u8],
    window: &[Piece],
    arrays: &[&[T]],
    map: &(impl Fn(usize, &T) -> [f32; 3] + Sync),
) -> usize {
    let used: usize = window.iter().map(|p| p.bytes).sum();
    let mut rest = &mut buffer[..used];
    let mut regions = Vec::with_capacity(window.len());
    for piece in window {
        let (region, tail) = std::mem::take(&mut rest).split_at_mut(piece.bytes);
        regions.push(region);
        rest = tail;
    }
    regions.into_par_iter().zip(window).for_each(|(region, piece)| {
        let all = arrays[piece.k];
        let first = piece.chunk * VEC3_CHUNK;
        let values = &all[first..all.len().min(first + VEC3_CHUNK)];
        match piece.part {
            Part::Dense => {
                for (o, value) in region.chunks_exact_mut(12).zip(values) {
                    put_le(o, &map(piece.k, value), f32::to_le_bytes);
                }
            }
            Part::Values => {
                let stored = values.iter().filter(|v| is_stored(*v));
                for (o, value) in region.chunks_exact_mut(12).zip(stored) {
                    put_le(o, &map(piece.k, value), f32::to_le_bytes);
                }
            }
            Part::Indices(bytes) => {
                let stored = values.iter().enumerate().filter(|(_, v)| is_stored(*v));
                for (o, (i, _)) in region.chunks_exact_mut(bytes).zip(stored) {
                    // The index fits in `bytes`: `index_bytes_for` chose them for the length.
                    o.copy_from_slice(&((first + i) as u32).to_le_bytes()[..bytes]);
                }
            }
            Part::Padding => region.fill(0),
        }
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
        let answers =
            w.deferred_vec3_batch(&[(&a, true), (&b, false)], negated, Some(1), Storage::Dense);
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
        let n =
            write_vec3s(&mut streamed, &[&a[..], &b[..]], &done.plan, negated).expect("in memory");
        assert_eq!(n, done.tail);
        assert_eq!(streamed[..4], 1.0f32.to_le_bytes());
        assert_eq!(streamed[24..28], (-7.0f32).to_le_bytes());
        // NaN ≠ NaN: compare the bytes, not the floats.
        assert_eq!(streamed[36..40], (-f32::NAN).to_le_bytes());
    }

    /// Describes `arrays` as one deferred batch after `held` bytes of other data, streams
    /// them, and answers the finished buffer with the whole BIN chunk.
    fn written(arrays: &[&[[f32; 3]]], storage: Storage) -> (FinishedBin, Vec<u8>) {
        let mut w = BinWriter::default();
        w.joints(&[1, 2, 3, 4], 3);
        let batch: Vec<(&[[f32; 3]], bool)> = arrays.iter().map(|a| (*a, true)).collect();
        w.deferred_vec3_batch(&batch, |_, v| *v, Some(ARRAY_BUFFER), storage);
        let done = w.finish();
        let mut bin = done.head.clone();
        let n = write_vec3s(&mut bin, arrays, &done.plan, |_, v| *v).expect("in memory");
        assert_eq!(n, done.tail, "the streamed length differs from the described one");
        (done, bin)
    }

    /// Decodes a VEC3 float accessor of `bin` as a reader would (dense or sparse).
    fn decoded(done: &FinishedBin, bin: &[u8], accessor: usize) -> Vec<[f32; 3]> {
        let a = &done.accessors[accessor];
        let view = |v: &Value| {
            let view = &done.views[v.as_u64().expect("view index") as usize];
            let offset = view["byteOffset"].as_u64().expect("offset") as usize;
            assert_eq!(offset % 4, 0, "views start on a 4-byte boundary");
            &bin[offset..offset + view["byteLength"].as_u64().expect("length") as usize]
        };
        let float3 = |b: &[u8]| -> [f32; 3] {
            std::array::from_fn(|c| {
                f32::from_le_bytes(b[4 * c..4 * c + 4].try_into().expect("four bytes"))
            })
        };
        let count = a["count"].as_u64().expect("count") as usize;
        let mut out = match a.get("bufferView") {
            Some(v) => view(v).chunks_exact(12).map(float3).collect(),
            None => vec![[0.0; 3]; count],
        };
        if let Some(sparse) = a.get("sparse") {
            let index_bytes = match sparse["indices"]["componentType"].as_u64() {
                Some(5121) => 1,
                Some(5123) => 2,
                _ => 4,
            };
            let indices = view(&sparse["indices"]["bufferView"]).chunks_exact(index_bytes);
            let values = view(&sparse["values"]["bufferView"]).chunks_exact(12);
            let mut last = None;
            for (i, v) in indices.zip(values) {
                let mut le = [0u8; 4];
                le[..index_bytes].copy_from_slice(i);
                let i = u32::from_le_bytes(le) as usize;
                assert!(last < Some(i), "sparse indices increase");
                last = Some(i);
                out[i] = float3(v);
            }
        }
        assert_eq!(out.len(), count);
        out
    }

    #[test]
    fn streaming_splits_arrays_across_windows_without_changing_the_bytes() {
        let big: Vec<[f32; 3]> =
            (0..WINDOW_BYTES / 12 + 1000).map(|i| [i as f32, -(i as f32), 0.5]).collect();
        let small = [[3.0f32, 2.0, 1.0]];
        let empty: [[f32; 3]; 0] = [];
        let arrays = [&small[..], &big[..], &empty[..], &small[..]];
        let (done, bin) = written(&arrays, Storage::Dense);
        let expected: Vec<u8> = arrays
            .iter()
            .flat_map(|a| a.iter())
            .flat_map(|v| v.iter().flat_map(|x| x.to_le_bytes()))
            .collect();
        assert!(bin[done.head.len()..] == expected, "the streamed bytes differ");
        let (done, bin) = written(&[&empty[..]], Storage::Dense);
        assert_eq!((done.tail, bin.len()), (0, done.head.len()));
    }

    #[test]
    fn mostly_zero_arrays_are_written_sparse_and_decode_to_the_same_values() {
        // Index widths 1, 2 and 4 bytes; zeros only; a dense array; -0.0 as zero; an
        // array sparse across several chunks and windows.
        let local = |n: usize, every: usize| -> Vec<[f32; 3]> {
            let value = |i: usize| [i as f32, 0.0, -0.5];
            (0..n).map(|i| if i % every == 1 { value(i) } else { [0.0, -0.0, 0.0] }).collect()
        };
        let (tiny, short, long) =
            (local(200, 7), local(40_000, 5), local(3 * WINDOW_BYTES / 12, 3));
        let zeros = vec![[0.0f32; 3]; 500];
        let full: Vec<[f32; 3]> = (0..300).map(|i| [1.0, i as f32, 2.0]).collect();
        let arrays = [&tiny[..], &short[..], &zeros[..], &full[..], &long[..]];
        let (done, bin) = written(&arrays, Storage::SparseWhenSmaller);
        let dense_bytes: usize = arrays.iter().map(|a| a.len() * 12).sum();
        assert!(done.tail < dense_bytes / 2, "{} of {dense_bytes} bytes", done.tail);
        let index_types: Vec<Value> = (1..=5)
            .map(|k| done.accessors[k]["sparse"]["indices"]["componentType"].clone())
            .collect();
        assert_eq!(index_types, [json!(5121), json!(5123), json!(5123), Value::Null, json!(5125)]);
        assert_eq!(done.accessors[3]["sparse"]["count"], 1, "zeros store one");
        assert!(done.accessors[4].get("bufferView").is_some(), "a full array stays dense");
        for (k, array) in arrays.iter().enumerate() {
            let back = decoded(&done, &bin, k + 1);
            assert!(back == *array, "array {k} decodes to other values");
            // The bounds count the zeros a sparse accessor leaves out.
            let min_y = array.iter().map(|v| v[1]).fold(f32::INFINITY, f32::min);
            assert_eq!(done.accessors[k + 1]["min"][1], json!(f64::from(min_y)));
        }
        let sparse_views = done.views.iter().filter(|v| v.get("target").is_none()).count();
        assert_eq!(sparse_views, 2 * 4, "sparse views carry no target");
        let sparse = done.accessors.iter().filter(|a| a.get("sparse").is_some()).count();
        assert_eq!(sparse, 4);
    }
}
