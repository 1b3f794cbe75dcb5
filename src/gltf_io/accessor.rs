//! Reading accessors: typed, bounds-checked, limit-checked views of buffer data.
//!
//! Guarantees:
//! - the accessor's type and component type are checked against what its use allows
//!   (per the glTF 2.0 specification, §3.7.2.1 for mesh attributes and §3.11 for
//!   animation samplers) *before* any data is read, and a mismatch names the accessor and
//!   the attribute;
//! - the element count is compared with [`Limits::max_accessor_count`] and the running
//!   total of decoded bytes with [`Limits::max_decoded_bytes`] before allocating;
//! - the buffer view lies inside its buffer and `byteOffset + stride·(count−1) + element
//!   size` lies inside the view; a `byteStride` is at least the element size and a
//!   multiple of 4;
//! - sparse accessors are applied on top of their base (or zeros), with indices checked to
//!   be strictly increasing and in range;
//! - normalized integers become `f32` as §3.11 defines (`c / 255`, `max(c / 127, −1)`, ...);
//! - every float read is finite; otherwise the error names the attribute and element.

use std::sync::atomic::{AtomicU64, Ordering};

use gltf::json;
use gltf::json::accessor::{ComponentType as Ct, Type};
use gltf::json::validation::Checked;

use super::GltfError;
use super::document::Document;
use super::limits::{self, Limits};

/// What a use of an accessor allows.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Expect {
    pub types: &'static [Type],
    pub float: bool,
    pub normalized: &'static [Ct],
    pub integer: &'static [Ct],
    /// What `KHR_mesh_quantization` adds when the file uses it: normalized and plain
    /// integer component types (read as the extension defines: `c / 127`, ... or `c`,
    /// with the node's transform doing the dequantization).
    pub quantized: Quantized,
    /// The rule in words, for the error message.
    pub description: &'static str,
}

/// The component types `KHR_mesh_quantization` allows for one use, beyond the base ones.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Quantized {
    pub normalized: &'static [Ct],
    pub integer: &'static [Ct],
}

impl Quantized {
    pub const NONE: Self = Self { normalized: &[], integer: &[] };
}

/// The allowed formats of each accessor use.
pub(crate) mod expect {
    use super::{Ct, Expect, Quantized, Type};

    const SIGNED_SMALL: &[Ct] = &[Ct::I8, Ct::I16];
    const SMALL: &[Ct] = &[Ct::I8, Ct::U8, Ct::I16, Ct::U16];

    const NORM_UNSIGNED: &[Ct] = &[Ct::U8, Ct::U16];
    const NORM_ANY: &[Ct] = &[Ct::I8, Ct::U8, Ct::I16, Ct::U16];

    /// VEC3 of FLOAT, with nothing quantized (animation outputs).
    const VEC3_FLOAT: Expect = Expect {
        types: &[Type::Vec3],
        float: true,
        normalized: &[],
        integer: &[],
        quantized: Quantized::NONE,
        description: "VEC3 of FLOAT",
    };
    pub const POSITION: Expect = Expect {
        quantized: Quantized { normalized: SMALL, integer: SMALL },
        description: "VEC3 of FLOAT (with KHR_mesh_quantization also of BYTE/UNSIGNED_BYTE/SHORT/UNSIGNED_SHORT, normalized or not)",
        ..VEC3_FLOAT
    };
    pub const NORMAL: Expect = Expect {
        quantized: Quantized { normalized: SIGNED_SMALL, integer: &[] },
        description: "VEC3 of FLOAT (with KHR_mesh_quantization also of normalized BYTE/SHORT)",
        ..VEC3_FLOAT
    };
    pub const TANGENT: Expect = Expect {
        types: &[Type::Vec4],
        float: true,
        normalized: &[],
        integer: &[],
        quantized: Quantized { normalized: SIGNED_SMALL, integer: &[] },
        description: "VEC4 of FLOAT (with KHR_mesh_quantization also of normalized BYTE/SHORT)",
    };
    pub const TEXCOORD: Expect = Expect {
        types: &[Type::Vec2],
        float: true,
        normalized: NORM_UNSIGNED,
        integer: &[],
        quantized: Quantized { normalized: SIGNED_SMALL, integer: SMALL },
        description: "VEC2 of FLOAT or of normalized UNSIGNED_BYTE/UNSIGNED_SHORT (with KHR_mesh_quantization also of BYTE/UNSIGNED_BYTE/SHORT/UNSIGNED_SHORT, normalized or not)",
    };
    pub const COLOR: Expect = Expect {
        types: &[Type::Vec3, Type::Vec4],
        float: true,
        normalized: NORM_UNSIGNED,
        integer: &[],
        quantized: Quantized::NONE,
        description: "VEC3/VEC4 of FLOAT or of normalized UNSIGNED_BYTE/UNSIGNED_SHORT",
    };
    pub const JOINTS: Expect = Expect {
        types: &[Type::Vec4],
        float: false,
        normalized: &[],
        integer: &[Ct::U8, Ct::U16],
        quantized: Quantized::NONE,
        description: "VEC4 of UNSIGNED_BYTE/UNSIGNED_SHORT",
    };
    pub const WEIGHTS: Expect = Expect {
        types: &[Type::Vec4],
        float: true,
        normalized: NORM_UNSIGNED,
        integer: &[],
        quantized: Quantized::NONE,
        description: "VEC4 of FLOAT or of normalized UNSIGNED_BYTE/UNSIGNED_SHORT",
    };
    /// A morph target's POSITION or NORMAL deltas.
    pub const MORPH_DELTA: Expect = Expect {
        quantized: Quantized { normalized: SIGNED_SMALL, integer: SIGNED_SMALL },
        description: "VEC3 of FLOAT (with KHR_mesh_quantization also of BYTE/SHORT, normalized or not)",
        ..VEC3_FLOAT
    };
    pub const INDICES: Expect = Expect {
        types: &[Type::Scalar],
        float: false,
        normalized: &[],
        integer: &[Ct::U8, Ct::U16, Ct::U32],
        quantized: Quantized::NONE,
        description: "SCALAR of UNSIGNED_BYTE/UNSIGNED_SHORT/UNSIGNED_INT",
    };
    pub const INVERSE_BIND: Expect = Expect {
        types: &[Type::Mat4],
        float: true,
        normalized: &[],
        integer: &[],
        quantized: Quantized::NONE,
        description: "MAT4 of FLOAT",
    };
    pub const TIMES: Expect = Expect {
        types: &[Type::Scalar],
        float: true,
        normalized: &[],
        integer: &[],
        quantized: Quantized::NONE,
        description: "SCALAR of FLOAT",
    };
    pub const VEC3_OUTPUT: Expect = VEC3_FLOAT;
    pub const ROTATION_OUTPUT: Expect = Expect {
        types: &[Type::Vec4],
        float: true,
        normalized: NORM_ANY,
        integer: &[],
        quantized: Quantized::NONE,
        description: "VEC4 of FLOAT or of a normalized integer type",
    };
    pub const WEIGHTS_OUTPUT: Expect = Expect {
        types: &[Type::Scalar],
        float: true,
        normalized: NORM_ANY,
        integer: &[],
        quantized: Quantized::NONE,
        description: "SCALAR of FLOAT or of a normalized integer type",
    };
    pub const CUSTOM: Expect = Expect {
        types: &[Type::Scalar, Type::Vec2, Type::Vec3, Type::Vec4],
        float: true,
        normalized: NORM_ANY,
        integer: &[Ct::I8, Ct::U8, Ct::I16, Ct::U16, Ct::U32],
        quantized: Quantized::NONE,
        description: "SCALAR, VEC2, VEC3 or VEC4",
    };
}

/// Float data of an accessor, `components` values per element.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Floats {
    pub values: Vec<f32>,
    pub components: usize,
    /// The file stored non-normalized integers (a hint that the data is a label).
    pub from_integers: bool,
}

/// The layout of one accessor, after its format was accepted.
#[derive(Debug, Clone, Copy)]
struct Layout {
    accessor_idx: usize,
    count: usize,
    components: usize,
    component_type: Ct,
    normalized: bool,
}

impl Layout {
    fn component_size(&self) -> usize {
        self.component_type.size()
    }

    /// Element size in bytes. Matrix column padding never applies: every accepted matrix
    /// is MAT4 of FLOAT.
    fn element_size(&self) -> usize {
        self.components * self.component_size()
    }
}

/// Reads accessors of one document, keeping the running total of decoded bytes.
pub(crate) struct AccessorReader<'d> {
    doc: &'d Document<'d>,
    limits: &'d Limits,
    /// Shared by the threads that read morph targets in parallel.
    decoded_bytes: AtomicU64,
}

impl<'d> AccessorReader<'d> {
    pub fn new(doc: &'d Document<'d>, limits: &'d Limits) -> Self {
        Self { doc, limits, decoded_bytes: AtomicU64::new(0) }
    }

    pub fn root(&self) -> &'d json::Root {
        &self.doc.root
    }

    pub fn limits(&self) -> &'d Limits {
        self.limits
    }

    /// The declared element count of an accessor.
    pub fn count(&self, accessor_idx: usize) -> Result<u64, GltfError> {
        Ok(self.accessor(accessor_idx)?.count.0)
    }

    /// Reads an accessor as `f32` (normalized integers scaled, plain integers converted).
    ///
    /// # Errors
    /// A format, bounds, limit or non-finite error naming `attribute`.
    pub fn floats(
        &self,
        accessor_idx: usize,
        attribute: &str,
        expect: &Expect,
    ) -> Result<Floats, GltfError> {
        let layout = self.layout(accessor_idx, attribute, expect)?;
        // Float data (nearly all of a rig's bytes: positions, normals, morph deltas) gets a
        // reader the compiler can inline; the rest goes through a function pointer.
        let values = if layout.component_type == Ct::F32 {
            self.gather(&layout, |b: &[u8]| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))?
        } else {
            self.gather(&layout, float_reader(layout.component_type, layout.normalized))?
        };
        check_finite(&values, layout.components, accessor_idx, attribute)?;
        let from_integers = layout.component_type != Ct::F32 && !layout.normalized;
        Ok(Floats { values, components: layout.components, from_integers })
    }

    /// Reads an accessor of unsigned integers (indices, joint indices).
    ///
    /// # Errors
    /// A format, bounds or limit error naming `attribute`.
    pub fn uints(
        &self,
        accessor_idx: usize,
        attribute: &str,
        expect: &Expect,
    ) -> Result<Vec<u32>, GltfError> {
        debug_assert!(!expect.float && expect.normalized.is_empty());
        let layout = self.layout(accessor_idx, attribute, expect)?;
        self.gather(&layout, uint_reader(layout.component_type))
    }

    /// Like [`Self::floats`], and also checks the element count (after the format and the
    /// count limit, so an absurd count is reported as such).
    pub fn floats_exact(
        &self,
        accessor_idx: usize,
        attribute: &str,
        expect: &Expect,
        expected_count: usize,
    ) -> Result<Floats, GltfError> {
        self.layout(accessor_idx, attribute, expect)?;
        self.check_count(accessor_idx, attribute, expected_count)?;
        self.floats(accessor_idx, attribute, expect)
    }

    /// Like [`Self::uints`], and also checks the element count.
    pub fn uints_exact(
        &self,
        accessor_idx: usize,
        attribute: &str,
        expect: &Expect,
        expected_count: usize,
    ) -> Result<Vec<u32>, GltfError> {
        self.layout(accessor_idx, attribute, expect)?;
        self.check_count(accessor_idx, attribute, expected_count)?;
        self.uints(accessor_idx, attribute, expect)
    }

    /// Fails unless the accessor has exactly `expected` elements.
    pub fn check_count(
        &self,
        accessor_idx: usize,
        attribute: &str,
        expected: usize,
    ) -> Result<(), GltfError> {
        let count = self.count(accessor_idx)?;
        if count == expected as u64 {
            Ok(())
        } else {
            Err(GltfError::CountMismatch {
                accessor_idx,
                attribute: attribute.to_owned(),
                count,
                expected: expected as u64,
            })
        }
    }

    fn accessor(&self, accessor_idx: usize) -> Result<&'d json::Accessor, GltfError> {
        self.doc.root.accessors.get(accessor_idx).ok_or_else(|| GltfError::Invalid {
            path: format!("accessors[{accessor_idx}]"),
            problem: "index out of range".into(),
        })
    }

    fn layout(
        &self,
        accessor_idx: usize,
        attribute: &str,
        expect: &Expect,
    ) -> Result<Layout, GltfError> {
        let accessor = self.accessor(accessor_idx)?;
        let (Checked::Valid(ty), Checked::Valid(ct)) = (accessor.type_, accessor.component_type)
        else {
            return Err(GltfError::Invalid {
                path: format!("accessors[{accessor_idx}]"),
                problem: "invalid type or componentType".into(),
            });
        };
        let ct = ct.0;
        if !accepts(expect, ty, ct, accessor.normalized, self.doc.quantized) {
            return Err(GltfError::AccessorFormat {
                accessor_idx,
                attribute: attribute.to_owned(),
                found: describe_format(ty, ct, accessor.normalized),
                expected: expect.description,
            });
        }
        let count = accessor.count.0;
        limits::check(
            format!("element count of accessor {accessor_idx} ({attribute})"),
            count,
            self.limits.max_accessor_count,
        )?;
        let count = usize::try_from(count).map_err(|_| GltfError::LimitExceeded {
            what: format!("element count of accessor {accessor_idx}"),
            value: count,
            limit: usize::MAX as u64,
        })?;
        Ok(Layout {
            accessor_idx,
            count,
            components: ty.multiplicity(),
            component_type: ct,
            normalized: accessor.normalized,
        })
    }

    /// Decodes the dense base (or zeros) and applies the sparse substitution.
    fn gather<T: Copy + Default>(
        &self,
        layout: &Layout,
        read: impl Fn(&[u8]) -> T + Copy,
    ) -> Result<Vec<T>, GltfError> {
        // `count` is within `max_accessor_count`; saturate anyway so that a configuration
        // with huge limits fails the budget instead of overflowing.
        let n_values = layout.count.saturating_mul(layout.components);
        self.charge((n_values as u64).saturating_mul(std::mem::size_of::<T>() as u64))?;
        let accessor = self.accessor(layout.accessor_idx)?;
        let mut out = match accessor.buffer_view {
            Some(view) => {
                self.dense(layout, view.value(), accessor.byte_offset.map_or(0, |o| o.0), read)?
            }
            None => vec![T::default(); n_values],
        };
        if let Some(sparse) = &accessor.sparse {
            self.apply_sparse(layout, sparse, &mut out, read)?;
        }
        Ok(out)
    }

    fn charge(&self, bytes: u64) -> Result<(), GltfError> {
        let mut refused = None;
        let charged =
            self.decoded_bytes.fetch_update(Ordering::Relaxed, Ordering::Relaxed, |before| {
                let total = before.saturating_add(bytes);
                match limits::check(
                    "total decoded accessor bytes",
                    total,
                    self.limits.max_decoded_bytes,
                ) {
                    Ok(()) => Some(total),
                    Err(e) => {
                        refused = Some(e);
                        None
                    }
                }
            });
        match (charged, refused) {
            (Err(_), Some(e)) => Err(e),
            _ => Ok(()),
        }
    }

    fn dense<T: Copy>(
        &self,
        layout: &Layout,
        view_idx: usize,
        byte_offset: u64,
        read: impl Fn(&[u8]) -> T,
    ) -> Result<Vec<T>, GltfError> {
        let (view, stride) = self.view(view_idx)?;
        let element_size = layout.element_size();
        let stride = match stride {
            None => element_size,
            Some(s) if s >= element_size && s % 4 == 0 => s,
            Some(s) => {
                return Err(GltfError::Stride {
                    accessor_idx: layout.accessor_idx,
                    view_idx,
                    stride: s as u64,
                    element_size: element_size as u64,
                });
            }
        };
        let mut out = Vec::with_capacity(layout.count * layout.components);
        if layout.count == 0 {
            return Ok(out);
        }
        let end = (stride as u64)
            .checked_mul(layout.count as u64 - 1)
            .and_then(|n| n.checked_add(byte_offset))
            .and_then(|n| n.checked_add(element_size as u64))
            .unwrap_or(u64::MAX);
        if end > view.len() as u64 {
            return Err(GltfError::AccessorOutOfView {
                accessor_idx: layout.accessor_idx,
                view_idx,
                end,
                view_len: view.len() as u64,
            });
        }
        let start = byte_offset as usize;
        let size = layout.component_size();
        if stride == element_size {
            // Tightly packed (morph deltas, positions, normals nearly always are): one pass
            // over the bytes, without slicing per element.
            let bytes = &view[start..start + layout.count * element_size];
            out.extend(bytes.chunks_exact(size).map(read));
            return Ok(out);
        }
        for element_idx in 0..layout.count {
            let element = &view[start + element_idx * stride..];
            out.extend((0..layout.components).map(|c| read(&element[c * size..])));
        }
        Ok(out)
    }

    fn apply_sparse<T: Copy>(
        &self,
        layout: &Layout,
        sparse: &json::accessor::sparse::Sparse,
        out: &mut [T],
        read: impl Fn(&[u8]) -> T,
    ) -> Result<(), GltfError> {
        let accessor_idx = layout.accessor_idx;
        let n_sparse = sparse.count.0;
        if n_sparse > layout.count as u64 {
            return Err(GltfError::SparseCount {
                accessor_idx,
                sparse_count: n_sparse,
                count: layout.count as u64,
            });
        }
        let n_sparse = n_sparse as usize;
        let Checked::Valid(index_type) = sparse.indices.component_type else {
            return Err(GltfError::Invalid {
                path: format!("accessors[{accessor_idx}].sparse.indices.componentType"),
                problem: "invalid value".into(),
            });
        };
        let index_size = index_type.0.size();
        let indices = self.packed(
            accessor_idx,
            sparse.indices.buffer_view.value(),
            sparse.indices.byte_offset.0,
            n_sparse * index_size,
        )?;
        let element_size = layout.element_size();
        let values = self.packed(
            accessor_idx,
            sparse.values.buffer_view.value(),
            sparse.values.byte_offset.0,
            n_sparse * element_size,
        )?;
        let read_index = uint_reader(index_type.0);
        let mut previous: Option<u32> = None;
        for entry_idx in 0..n_sparse {
            let index = read_index(&indices[entry_idx * index_size..]);
            if previous.is_some_and(|p| index <= p) {
                return Err(GltfError::SparseOrder { accessor_idx, entry_idx });
            }
            if index as usize >= layout.count {
                return Err(GltfError::SparseIndex {
                    accessor_idx,
                    entry_idx,
                    index: u64::from(index),
                    count: layout.count as u64,
                });
            }
            previous = Some(index);
            let element = &values[entry_idx * element_size..];
            for c in 0..layout.components {
                out[index as usize * layout.components + c] =
                    read(&element[c * layout.component_size()..]);
            }
        }
        Ok(())
    }

    /// `len` tightly packed bytes at `offset` inside a view (sparse indices and values).
    fn packed(
        &self,
        accessor_idx: usize,
        view_idx: usize,
        offset: u64,
        len: usize,
    ) -> Result<&'d [u8], GltfError> {
        let (view, _) = self.view(view_idx)?;
        let end = offset.saturating_add(len as u64);
        if end > view.len() as u64 {
            return Err(GltfError::AccessorOutOfView {
                accessor_idx,
                view_idx,
                end,
                view_len: view.len() as u64,
            });
        }
        Ok(&view[offset as usize..end as usize])
    }

    /// The bytes of a buffer view (checked against its buffer) and its byte stride.
    fn view(&self, view_idx: usize) -> Result<(&'d [u8], Option<usize>), GltfError> {
        let root = &self.doc.root;
        let view = root.buffer_views.get(view_idx).ok_or_else(|| GltfError::Invalid {
            path: format!("bufferViews[{view_idx}]"),
            problem: "index out of range".into(),
        })?;
        let buffer_idx = view.buffer.value();
        let (Some(buffer), Some(declared)) =
            (self.doc.buffers.get(buffer_idx), root.buffers.get(buffer_idx))
        else {
            return Err(GltfError::Invalid {
                path: format!("bufferViews[{view_idx}].buffer"),
                problem: "index out of range".into(),
            });
        };
        let buffer_len = declared.byte_length.0;
        let offset = view.byte_offset.map_or(0, |o| o.0);
        let end = offset.saturating_add(view.byte_length.0);
        if end > buffer_len {
            return Err(GltfError::ViewOutOfBuffer { view_idx, buffer_idx, end, buffer_len });
        }
        // `Document` guarantees the data holds at least `byteLength` bytes.
        Ok((&buffer[offset as usize..end as usize], view.byte_stride.map(|s| s.0)))
    }
}

/// Whether `expect` admits the format; `quantized`: the file uses `KHR_mesh_quantization`.
fn accepts(expect: &Expect, ty: Type, ct: Ct, normalized: bool, quantized: bool) -> bool {
    let extra = if quantized { expect.quantized } else { Quantized::NONE };
    let component_ok = match (ct, normalized) {
        (Ct::F32, false) => expect.float,
        (Ct::F32, true) => false,
        (_, true) => expect.normalized.contains(&ct) || extra.normalized.contains(&ct),
        (_, false) => expect.integer.contains(&ct) || extra.integer.contains(&ct),
    };
    component_ok && expect.types.contains(&ty)
}

fn describe_format(ty: Type, ct: Ct, normalized: bool) -> String {
    let ty = match ty {
        Type::Scalar => "SCALAR",
        Type::Vec2 => "VEC2",
        Type::Vec3 => "VEC3",
        Type::Vec4 => "VEC4",
        Type::Mat2 => "MAT2",
        Type::Mat3 => "MAT3",
        Type::Mat4 => "MAT4",
    };
    let ct = match ct {
        Ct::I8 => "BYTE",
        Ct::U8 => "UNSIGNED_BYTE",
        Ct::I16 => "SHORT",
        Ct::U16 => "UNSIGNED_SHORT",
        Ct::U32 => "UNSIGNED_INT",
        Ct::F32 => "FLOAT",
    };
    if normalized { format!("{ty} of normalized {ct}") } else { format!("{ty} of {ct}") }
}

fn check_finite(
    values: &[f32],
    components: usize,
    accessor_idx: usize,
    attribute: &str,
) -> Result<(), GltfError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(GltfError::NonFinite {
            accessor_idx,
            attribute: attribute.to_owned(),
            element_idx: i / components,
        }),
    }
}

// The readers below take a slice that starts at the component; the caller has checked
// that the whole element lies inside the view, so indexing cannot fail.

fn float_reader(ct: Ct, normalized: bool) -> fn(&[u8]) -> f32 {
    match (ct, normalized) {
        (Ct::F32, _) => |b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
        (Ct::I8, true) => |b| (f32::from(b[0] as i8) / 127.0).max(-1.0),
        (Ct::U8, true) => |b| f32::from(b[0]) / 255.0,
        (Ct::I16, true) => |b| (f32::from(i16::from_le_bytes([b[0], b[1]])) / 32767.0).max(-1.0),
        (Ct::U16, true) => |b| f32::from(u16::from_le_bytes([b[0], b[1]])) / 65535.0,
        (Ct::I8, false) => |b| f32::from(b[0] as i8),
        (Ct::U8, false) => |b| f32::from(b[0]),
        (Ct::I16, false) => |b| f32::from(i16::from_le_bytes([b[0], b[1]])),
        (Ct::U16, false) => |b| f32::from(u16::from_le_bytes([b[0], b[1]])),
        // Normalized UNSIGNED_INT is not allowed by glTF and never accepted by `Expect`.
        (Ct::U32, _) => |b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f32,
    }
}

fn uint_reader(ct: Ct) -> fn(&[u8]) -> u32 {
    match ct {
        Ct::U8 | Ct::I8 => |b| u32::from(b[0]),
        Ct::U16 | Ct::I16 => |b| u32::from(u16::from_le_bytes([b[0], b[1]])),
        Ct::U32 | Ct::F32 => |b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]),
    }
}

#[cfg(test)]
mod tests {
    use std::borrow::Cow;

    use super::*;
    use crate::gltf_io::glb::Container;

    /// A document with one buffer holding `bin` and the given views and accessors.
    fn doc_with(bin: &[u8], views: &str, accessors: &str) -> Document<'static> {
        doc_using(&[], bin, views, accessors)
    }

    /// [`doc_with`] for a file that uses (and requires) `extensions`.
    fn doc_using(
        extensions: &[&str],
        bin: &[u8],
        views: &str,
        accessors: &str,
    ) -> Document<'static> {
        let extensions = serde_json::to_string(extensions).expect("names");
        let json = format!(
            r#"{{"asset":{{"version":"2.0"}},"extensionsUsed":{extensions},"extensionsRequired":{extensions},"buffers":[{{"byteLength":{}}}],"bufferViews":{views},"accessors":{accessors}}}"#,
            bin.len()
        );
        let bin: &'static [u8] = Box::leak(bin.to_vec().into_boxed_slice());
        let json: &'static [u8] = Box::leak(json.into_bytes().into_boxed_slice());
        let doc = Document::parse(
            Container { json, bin: Some(bin) },
            &Limits::default(),
            &mut Vec::new(),
        );
        let doc = doc.expect("fixture parses");
        assert!(matches!(doc.buffers[0], Cow::Borrowed(_)));
        doc
    }

    fn f32_bytes(values: &[f32]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    #[test]
    fn quantized_attributes_are_read_when_the_file_uses_khr_mesh_quantization() {
        // Two VEC3 positions of normalized SHORT with gltfpack's 8-byte stride, then two
        // of plain UNSIGNED_SHORT, then two normalized BYTE normals (4-byte stride).
        let shorts: [i16; 8] = [32767, -32767, 0, 0, 16384, 0, -16384, 0];
        let mut bin: Vec<u8> = shorts.iter().flat_map(|v| v.to_le_bytes()).collect();
        let plain: [u16; 8] = [1, 2, 3, 0, 400, 500, 65535, 0];
        bin.extend(plain.iter().flat_map(|v| v.to_le_bytes()));
        bin.extend([127u8, 0, 0x81, 0, 0, 127, 0, 0]);
        let views = r#"[{"buffer":0,"byteLength":16,"byteStride":8},{"buffer":0,"byteOffset":16,"byteLength":16,"byteStride":8},{"buffer":0,"byteOffset":32,"byteLength":8,"byteStride":4}]"#;
        let accessors = r#"[{"bufferView":0,"componentType":5122,"normalized":true,"count":2,"type":"VEC3"},{"bufferView":1,"componentType":5123,"count":2,"type":"VEC3"},{"bufferView":2,"componentType":5120,"normalized":true,"count":2,"type":"VEC3"}]"#;
        let limits = Limits::default();
        let doc = doc_using(&["KHR_mesh_quantization"], &bin, views, accessors);
        assert!(doc.quantized);
        let reader = AccessorReader::new(&doc, &limits);
        let normalized = reader.floats(0, "POSITION", &expect::POSITION).expect("quantized");
        let half = 16384.0 / 32767.0;
        assert_eq!(normalized.values, vec![1.0, -1.0, 0.0, half, 0.0, -half]);
        let plain = reader.floats(1, "POSITION", &expect::POSITION).expect("quantized");
        assert_eq!(plain.values, vec![1.0, 2.0, 3.0, 400.0, 500.0, 65535.0]);
        let normals = reader.floats(2, "NORMAL", &expect::NORMAL).expect("quantized");
        assert_eq!(normals.values, vec![1.0, 0.0, -1.0, 0.0, 1.0, 0.0]);
        // Plain integers are no normal, nor animation data, even so.
        assert!(reader.floats(1, "NORMAL", &expect::NORMAL).is_err());
        assert!(reader.floats(1, "translation", &expect::VEC3_OUTPUT).is_err());

        // Without the extension the same data is refused, naming the rule.
        let plain_doc = doc_with(&bin, views, accessors);
        let reader = AccessorReader::new(&plain_doc, &limits);
        let err = reader.floats(0, "POSITION", &expect::POSITION).expect_err("not declared");
        assert!(
            matches!(&err, GltfError::AccessorFormat { attribute, .. } if attribute == "POSITION"),
            "{err}"
        );
        assert!(err.to_string().contains("KHR_mesh_quantization"), "{err}");
    }

    #[test]
    fn strided_floats_skip_the_gap() {
        // Two VEC3 elements with a 16-byte stride (4 bytes of padding each).
        let bin = f32_bytes(&[1.0, 2.0, 3.0, 99.0, 4.0, 5.0, 6.0, 99.0]);
        let doc = doc_with(
            &bin,
            r#"[{"buffer":0,"byteLength":32,"byteStride":16}]"#,
            r#"[{"bufferView":0,"componentType":5126,"count":2,"type":"VEC3"}]"#,
        );
        let limits = Limits::default();
        let reader = AccessorReader::new(&doc, &limits);
        let f = reader.floats(0, "NORMAL", &expect::NORMAL).expect("valid");
        assert_eq!(f.values, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(f.components, 3);
    }

    #[test]
    fn stride_smaller_than_element_is_rejected() {
        let bin = f32_bytes(&[0.0; 8]);
        let doc = doc_with(
            &bin,
            r#"[{"buffer":0,"byteLength":32,"byteStride":8}]"#,
            r#"[{"bufferView":0,"componentType":5126,"count":2,"type":"VEC3"}]"#,
        );
        let limits = Limits::default();
        let reader = AccessorReader::new(&doc, &limits);
        let err = reader.floats(0, "NORMAL", &expect::NORMAL).expect_err("bad stride");
        assert_eq!(
            err,
            GltfError::Stride { accessor_idx: 0, view_idx: 0, stride: 8, element_size: 12 }
        );
    }

    #[test]
    fn accessor_past_its_view_is_rejected_before_reading() {
        let bin = f32_bytes(&[0.0; 6]);
        let doc = doc_with(
            &bin,
            r#"[{"buffer":0,"byteLength":24}]"#,
            r#"[{"bufferView":0,"byteOffset":4,"componentType":5126,"count":2,"type":"VEC3"}]"#,
        );
        let limits = Limits::default();
        let reader = AccessorReader::new(&doc, &limits);
        let err = reader.floats(0, "POSITION", &expect::POSITION).expect_err("past view");
        assert_eq!(
            err,
            GltfError::AccessorOutOfView { accessor_idx: 0, view_idx: 0, end: 28, view_len: 24 }
        );
    }

    #[test]
    fn view_past_its_buffer_is_rejected() {
        let bin = f32_bytes(&[0.0; 3]);
        let doc = doc_with(
            &bin,
            r#"[{"buffer":0,"byteOffset":4,"byteLength":12}]"#,
            r#"[{"bufferView":0,"componentType":5126,"count":1,"type":"VEC3"}]"#,
        );
        let limits = Limits::default();
        let reader = AccessorReader::new(&doc, &limits);
        let err = reader.floats(0, "POSITION", &expect::POSITION).expect_err("past buffer");
        assert_eq!(
            err,
            GltfError::ViewOutOfBuffer { view_idx: 0, buffer_idx: 0, end: 16, buffer_len: 12 }
        );
    }

    #[test]
    fn normalized_integers_follow_the_spec() {
        let bin = [255u8, 0, 128, 0, 0x81, 0x7F, 0x80, 0];
        let doc = doc_with(
            &bin,
            r#"[{"buffer":0,"byteLength":4},{"buffer":0,"byteOffset":4,"byteLength":4}]"#,
            r#"[{"bufferView":0,"componentType":5121,"normalized":true,"count":1,"type":"VEC4"},
                {"bufferView":1,"componentType":5120,"normalized":true,"count":1,"type":"VEC4"}]"#,
        );
        let limits = Limits::default();
        let reader = AccessorReader::new(&doc, &limits);
        let w = reader.floats(0, "WEIGHTS_0", &expect::WEIGHTS).expect("u8 weights");
        assert_eq!(w.values, vec![1.0, 0.0, 128.0 / 255.0, 0.0]);
        let r = reader.floats(1, "rotation", &expect::ROTATION_OUTPUT).expect("i8 rotation");
        assert_eq!(r.values, vec![-1.0, 1.0, -1.0, 0.0]);
    }

    #[test]
    fn wrong_component_type_names_accessor_and_attribute() {
        let bin = [0u8; 12];
        let doc = doc_with(
            &bin,
            r#"[{"buffer":0,"byteLength":12}]"#,
            r#"[{"bufferView":0,"componentType":5123,"count":2,"type":"VEC3"}]"#,
        );
        let limits = Limits::default();
        let reader = AccessorReader::new(&doc, &limits);
        let err = reader.floats(0, "POSITION", &expect::POSITION).expect_err("u16 positions");
        assert_eq!(
            err.to_string(),
            "accessor 0 (POSITION) is VEC3 of UNSIGNED_SHORT, but POSITION must be VEC3 of FLOAT \
             (with KHR_mesh_quantization also of BYTE/UNSIGNED_BYTE/SHORT/UNSIGNED_SHORT, \
             normalized or not)"
        );
    }

    #[test]
    fn sparse_accessor_without_view_starts_from_zeros() {
        // Indices (u16) 1 and 3, then two VEC3 values.
        let mut bin = vec![1u8, 0, 3, 0];
        bin.extend(f32_bytes(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]));
        let doc = doc_with(
            &bin,
            r#"[{"buffer":0,"byteLength":4},{"buffer":0,"byteOffset":4,"byteLength":24}]"#,
            r#"[{"componentType":5126,"count":4,"type":"VEC3","sparse":{"count":2,
                 "indices":{"bufferView":0,"componentType":5123},"values":{"bufferView":1}}}]"#,
        );
        let limits = Limits::default();
        let reader = AccessorReader::new(&doc, &limits);
        let f = reader.floats(0, "morph POSITION", &expect::MORPH_DELTA).expect("sparse");
        assert_eq!(f.values, vec![0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn sparse_indices_must_increase_and_stay_in_range() {
        let mut bin = vec![3u8, 1];
        bin.extend([0, 0]);
        bin.extend(f32_bytes(&[0.0; 6]));
        let views = r#"[{"buffer":0,"byteLength":2},{"buffer":0,"byteOffset":4,"byteLength":24}]"#;
        let accessor = |count: u32| {
            format!(
                r#"[{{"componentType":5126,"count":{count},"type":"VEC3","sparse":{{"count":2,
                 "indices":{{"bufferView":0,"componentType":5121}},"values":{{"bufferView":1}}}}}}]"#
            )
        };
        let doc = doc_with(&bin, views, &accessor(4));
        let limits = Limits::default();
        let reader = AccessorReader::new(&doc, &limits);
        assert_eq!(
            reader.floats(0, "x", &expect::MORPH_DELTA),
            Err(GltfError::SparseOrder { accessor_idx: 0, entry_idx: 1 })
        );
        let doc = doc_with(&bin, views, &accessor(3));
        let limits = Limits::default();
        let reader = AccessorReader::new(&doc, &limits);
        assert_eq!(
            reader.floats(0, "x", &expect::MORPH_DELTA),
            Err(GltfError::SparseIndex { accessor_idx: 0, entry_idx: 0, index: 3, count: 3 })
        );
    }

    #[test]
    fn absurd_count_is_rejected_before_allocating() {
        let doc = doc_with(
            &[0u8; 4],
            r#"[{"buffer":0,"byteLength":4}]"#,
            r#"[{"componentType":5126,"count":4000000000000,"type":"VEC3","sparse":{"count":1,
                 "indices":{"bufferView":0,"componentType":5121},"values":{"bufferView":0}}}]"#,
        );
        let limits = Limits::default();
        let reader = AccessorReader::new(&doc, &limits);
        let err = reader.floats(0, "POSITION", &expect::POSITION).expect_err("absurd");
        assert!(matches!(err, GltfError::LimitExceeded { value: 4_000_000_000_000, .. }), "{err}");
    }

    #[test]
    fn decoded_bytes_budget_covers_the_whole_read() {
        let bin = f32_bytes(&[0.0; 3]);
        let doc = doc_with(
            &bin,
            r#"[{"buffer":0,"byteLength":12}]"#,
            r#"[{"bufferView":0,"componentType":5126,"count":1,"type":"VEC3"}]"#,
        );
        let limits = Limits { max_decoded_bytes: 20, ..Limits::default() };
        let reader = AccessorReader::new(&doc, &limits);
        assert!(reader.floats(0, "a", &expect::POSITION).is_ok());
        assert!(matches!(
            reader.floats(0, "a", &expect::POSITION),
            Err(GltfError::LimitExceeded { .. })
        ));
    }

    #[test]
    fn non_finite_floats_name_the_element() {
        let bin = f32_bytes(&[0.0, 0.0, 0.0, 1.0, f32::NAN, 0.0]);
        let doc = doc_with(
            &bin,
            r#"[{"buffer":0,"byteLength":24}]"#,
            r#"[{"bufferView":0,"componentType":5126,"count":2,"type":"VEC3"}]"#,
        );
        let limits = Limits::default();
        let reader = AccessorReader::new(&doc, &limits);
        let err = reader.floats(0, "POSITION", &expect::POSITION).expect_err("nan");
        assert_eq!(
            err,
            GltfError::NonFinite { accessor_idx: 0, attribute: "POSITION".into(), element_idx: 1 }
        );
    }

    #[test]
    fn indices_of_each_width() {
        let bin = [7u8, 0, 0, 0, 8, 0, 0, 0, 9, 0, 0, 0];
        let doc = doc_with(
            &bin,
            r#"[{"buffer":0,"byteLength":12}]"#,
            r#"[{"bufferView":0,"componentType":5125,"count":3,"type":"SCALAR"},
                {"bufferView":0,"componentType":5123,"count":2,"type":"SCALAR"}]"#,
        );
        let limits = Limits::default();
        let reader = AccessorReader::new(&doc, &limits);
        assert_eq!(reader.uints(0, "indices", &expect::INDICES).expect("u32"), vec![7, 8, 9]);
        assert_eq!(reader.uints(1, "indices", &expect::INDICES).expect("u16"), vec![7, 0]);
    }
}
