//! The binary buffer of a GLB being written, with its buffer views and accessors.
//!
//! Guarantees: little-endian data; every buffer view starts on a 4-byte boundary and is
//! used by exactly one accessor, so no `byteStride` is needed; vertex data views carry
//! target ARRAY_BUFFER and index views ELEMENT_ARRAY_BUFFER; `min`/`max` are the exact
//! `f32` bounds of the data, written as the `f64` of each `f32` so that a reader
//! compares equal values.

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
    pub views: Vec<Value>,
    pub accessors: Vec<Value>,
}

impl BinWriter {
    /// A writer whose buffer holds `bytes` before it has to grow.
    pub fn with_capacity(bytes: usize) -> Self {
        Self { bin: vec![0; bytes], ..Self::default() }
    }

    /// Bytes written so far (a multiple of 4).
    pub fn len(&self) -> usize {
        self.len
    }

    /// The buffer, cut to what was written.
    pub fn into_bin(mut self) -> Vec<u8> {
        self.bin.truncate(self.len);
        self.bin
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

    /// Several VEC3 float arrays `(values, bounds)`, laid out and described exactly as
    /// consecutive arrays written one by one would (views and accessors in order), but
    /// filled in parallel across the arrays as well as within each: an 11k skin's 53
    /// morph targets are one chunk each, so array by array one core would do the work.
    /// `map(k, value)` gives the floats of a value of array `k`. Answers each array's
    /// accessor and whether all its values are finite.
    pub fn vec3_batch<T: Sync>(
        &mut self,
        arrays: &[(&[T], bool)],
        map: impl Fn(usize, &T) -> [f32; 3] + Sync,
        target: Option<u32>,
    ) -> Vec<(usize, bool)> {
        let start = self.len;
        let end = start + arrays.iter().map(|(values, _)| values.len() * 12).sum::<usize>();
        if self.bin.len() < end {
            // Past the estimate: grow by half (the new bytes are zeroed, on this thread).
            self.bin.resize(end.max(self.bin.len() + self.bin.len() / 2), 0);
        }
        // 12 bytes per value keeps every view on a 4-byte boundary without padding.
        let mut rest = &mut self.bin[start..end];
        let mut regions = Vec::with_capacity(arrays.len());
        for (values, _) in arrays {
            let (region, tail) = std::mem::take(&mut rest).split_at_mut(values.len() * 12);
            regions.push(region);
            rest = tail;
        }
        let extents: Vec<Extent> = regions
            .into_par_iter()
            .zip(arrays)
            .enumerate()
            .map(|(k, (region, (values, _)))| fill_vec3s(region, values, |v| map(k, v)))
            .collect();
        let mut offset = start;
        let mut answers = Vec::with_capacity(arrays.len());
        for ((values, bounds), extent) in arrays.iter().zip(extents) {
            let length = values.len() * 12;
            let mut view = json!({"buffer": 0, "byteOffset": offset, "byteLength": length});
            if let Some(target) = target {
                view["target"] = json!(target);
            }
            self.views.push(view);
            offset += length;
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
        self.len = end;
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

/// Elements per parallel chunk of [`BinWriter::vec3_batch`].
const VEC3_CHUNK: usize = 16 * 1024;

/// Writes `map(value)` of each of `values` into `bytes` (12 per value), in parallel
/// chunks, and answers their bounds and finiteness.
fn fill_vec3s<T: Sync>(
    bytes: &mut [u8],
    values: &[T],
    map: impl Fn(&T) -> [f32; 3] + Sync,
) -> Extent {
    bytes
        .par_chunks_mut(12 * VEC3_CHUNK)
        .zip(values.par_chunks(VEC3_CHUNK))
        .map(|(bytes, chunk)| {
            let mut extent = Extent::EMPTY;
            for (out, value) in bytes.chunks_exact_mut(12).zip(chunk) {
                let v = map(value);
                extent.add(&v);
                put_le(out, &v, f32::to_le_bytes);
            }
            extent
        })
        .reduce(|| Extent::EMPTY, Extent::merge)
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
        assert_eq!(w.len() % 4, 0);
        assert_eq!(w.into_bin().len(), 8 + 24);
    }

    #[test]
    fn a_batch_is_laid_out_as_its_arrays_one_by_one() {
        let a = [[1.0, -2.0, 3.0], [0.5, 4.0, -1.0]];
        let b = [[7.0, 8.0, 9.0], [f32::NAN, 0.0, 0.0], [1.0, 1.0, 1.0]];
        let negated = |k: usize, v: &[f32; 3]| if k == 1 { v.map(|x| -x) } else { *v };
        // With a byte of joints first, so the batch starts past the buffer's start.
        let mut together = BinWriter::with_capacity(4);
        together.joints(&[1, 2, 3, 4], 3);
        let answers = together.vec3_batch(&[(&a, true), (&b, false)], negated, Some(1));
        let mut apart = BinWriter::default();
        apart.joints(&[1, 2, 3, 4], 3);
        let first = apart.vec3_batch(&[(&a, true)], |_, v| *v, Some(1));
        let second = apart.vec3_batch(&[(&b, false)], |_, v| v.map(|x| -x), Some(1));
        assert_eq!(answers, vec![first[0], second[0]]);
        assert_eq!(answers, vec![(1, true), (2, false)]);
        assert_eq!(together.views, apart.views);
        assert_eq!(together.accessors, apart.accessors);
        assert_eq!(together.accessors[1]["min"], json!([0.5, -2.0, -1.0]));
        assert!(together.accessors[2].get("min").is_none());
        assert_eq!(together.views[2]["byteOffset"], 4 + 24);
        let (x, y) = (together.into_bin(), apart.into_bin());
        assert_eq!(x.len(), 4 + 24 + 36);
        // NaN ≠ NaN: compare the bytes, not the floats.
        assert_eq!(x, y);
        assert_eq!(x[4 + 24..4 + 28], (-7.0f32).to_le_bytes());
    }
}
