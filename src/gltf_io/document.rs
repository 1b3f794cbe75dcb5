//! A parsed, validated glTF document with its buffers resolved in memory.
//!
//! Guarantees of [`Document::parse`]:
//! - the JSON is parsed by `gltf::json` and checked by the crate's validation (index
//!   ranges, enum values, required fields); a validation failure names its JSON path;
//! - buffer data comes only from the GLB BIN chunk or base64 `data:` URIs. Any other URI
//!   (`file:`, a relative path, `http:`) is refused and nothing is ever opened. Images are
//!   never touched: rigs carry no materials;
//! - every buffer holds at least its declared `byteLength`;
//! - the node count is within [`Limits::max_nodes`];
//! - `KHR_mesh_quantization` is implemented (the accessor reader then admits its integer
//!   vertex attributes, [`Document::quantized`]); other required extensions that change
//!   geometry (Draco, meshopt compression) are refused by name; required material or
//!   texture extensions are ignored with a warning, since materials are not carried.

use std::borrow::Cow;

use base64::Engine as _;
use gltf::json;
use gltf::json::validation::{Checked, Validate};

use super::GltfError;
use super::glb::Container;
use super::limits::{self, Limits};

/// Required extensions that only concern materials, textures or lights: safe to ignore.
const IGNORABLE_EXTENSION_PREFIXES: &[&str] =
    &["KHR_materials_", "KHR_texture_", "EXT_texture_", "KHR_lights_"];

/// Required extensions this reader implements.
const SUPPORTED_EXTENSIONS: &[&str] = &[QUANTIZATION];

/// Integer vertex attributes, dequantized by the node transform: what gltfpack and
/// other optimisers write.
const QUANTIZATION: &str = "KHR_mesh_quantization";

/// A glTF document whose JSON passed validation and whose buffers are in memory.
pub(crate) struct Document<'a> {
    pub root: json::Root,
    /// Buffer data by buffer index, each at least `byteLength` long.
    pub buffers: Vec<Cow<'a, [u8]>>,
    /// The file uses `KHR_mesh_quantization`: vertex attributes may be integers.
    pub quantized: bool,
}

impl<'a> Document<'a> {
    /// Parses and validates the JSON of a container and resolves its buffers.
    ///
    /// # Errors
    /// [`GltfError::Json`] for malformed JSON, [`GltfError::Invalid`] for a validation
    /// failure, [`GltfError::ExternalUri`] for a buffer outside the file, and the buffer
    /// and limit errors described in the module docs.
    pub fn parse(
        container: Container<'a>,
        limits: &Limits,
        warnings: &mut Vec<String>,
    ) -> Result<Self, GltfError> {
        let root = json::Root::from_slice(container.json).map_err(|e| GltfError::Json {
            line: e.line(),
            column: e.column(),
            message: e.to_string(),
        })?;
        limits::check("node count", root.nodes.len() as u64, limits.max_nodes)?;
        check_required_extensions(&root, warnings)?;
        check_position_indices(&root)?;
        validate(&root)?;
        let buffers = resolve_buffers(&root, container.bin)?;
        let quantized = root.extensions_used.iter().any(|e| e == QUANTIZATION)
            || root.extensions_required.iter().any(|e| e == QUANTIZATION);
        Ok(Self { root, buffers, quantized })
    }
}

fn check_required_extensions(
    root: &json::Root,
    warnings: &mut Vec<String>,
) -> Result<(), GltfError> {
    for name in &root.extensions_required {
        if SUPPORTED_EXTENSIONS.contains(&name.as_str()) {
            continue;
        }
        if IGNORABLE_EXTENSION_PREFIXES.iter().any(|p| name.starts_with(p)) {
            warnings.push(format!("ignoring required extension {name:?} (materials, textures and lights are not carried)"));
        } else {
            return Err(GltfError::UnsupportedExtension { name: name.clone() });
        }
    }
    Ok(())
}

/// `gltf-json` 1.4 indexes `accessors[POSITION]` without a bounds check while validating
/// a primitive, so an out-of-range POSITION index must be caught before validation.
fn check_position_indices(root: &json::Root) -> Result<(), GltfError> {
    for (mesh_idx, mesh) in root.meshes.iter().enumerate() {
        for (primitive_idx, primitive) in mesh.primitives.iter().enumerate() {
            let position =
                primitive.attributes.get(&Checked::Valid(json::mesh::Semantic::Positions));
            if let Some(index) = position
                && index.value() >= root.accessors.len()
            {
                return Err(GltfError::Invalid {
                    path: format!(
                        "meshes[{mesh_idx}].primitives[{primitive_idx}].attributes[\"POSITION\"]"
                    ),
                    problem: format!(
                        "accessor {} does not exist ({} accessors)",
                        index.value(),
                        root.accessors.len()
                    ),
                });
            }
        }
    }
    Ok(())
}

fn validate(root: &json::Root) -> Result<(), GltfError> {
    let mut first: Option<(String, json::validation::Error)> = None;
    root.validate(root, json::Path::new, &mut |path, error| {
        let path = path().to_string();
        // Required extensions were judged by `check_required_extensions`.
        let handled =
            error == json::validation::Error::Unsupported && path.starts_with("extensionsRequired");
        if first.is_none() && !handled {
            first = Some((path, error));
        }
    });
    match first {
        None => Ok(()),
        Some((path, error)) => {
            Err(GltfError::Invalid { path, problem: describe(error).to_owned() })
        }
    }
}

fn describe(error: json::validation::Error) -> &'static str {
    use json::validation::Error as E;
    match error {
        E::IndexOutOfBounds => "index out of range",
        E::Invalid => "invalid value",
        E::Missing => "required value missing",
        E::Oversize => "size exceeds what this platform can address",
        E::Unsupported => "unsupported",
    }
}

fn resolve_buffers<'a>(
    root: &json::Root,
    bin: Option<&'a [u8]>,
) -> Result<Vec<Cow<'a, [u8]>>, GltfError> {
    root.buffers
        .iter()
        .enumerate()
        .map(|(buffer_idx, buffer)| {
            let data = buffer_data(buffer_idx, buffer, bin)?;
            let declared = buffer.byte_length.0;
            if (data.len() as u64) < declared {
                return Err(GltfError::BufferTooShort {
                    buffer_idx,
                    declared,
                    actual: data.len() as u64,
                });
            }
            Ok(data)
        })
        .collect()
}

fn buffer_data<'a>(
    buffer_idx: usize,
    buffer: &json::Buffer,
    bin: Option<&'a [u8]>,
) -> Result<Cow<'a, [u8]>, GltfError> {
    match (&buffer.uri, bin) {
        (None, Some(bin)) if buffer_idx == 0 => Ok(Cow::Borrowed(bin)),
        (None, _) => Err(GltfError::BufferMissing { buffer_idx }),
        (Some(uri), _) => decode_data_uri(uri).map(Cow::Owned).map_err(|refusal| match refusal {
            UriRefusal::External => {
                GltfError::ExternalUri { what: buffer_label(buffer_idx, buffer), uri: uri.clone() }
            }
            UriRefusal::Malformed(reason) => GltfError::DataUri { buffer_idx, reason },
        }),
    }
}

fn buffer_label(buffer_idx: usize, buffer: &json::Buffer) -> String {
    match &buffer.name {
        Some(name) => format!("buffer {buffer_idx} ({name:?})"),
        None => format!("buffer {buffer_idx}"),
    }
}

enum UriRefusal {
    External,
    Malformed(String),
}

/// Decodes `data:[<mime>][;base64],<payload>`; any other scheme or a path is external.
fn decode_data_uri(uri: &str) -> Result<Vec<u8>, UriRefusal> {
    let Some(rest) = uri.strip_prefix("data:") else {
        return Err(UriRefusal::External);
    };
    let Some((header, payload)) = rest.split_once(',') else {
        return Err(UriRefusal::Malformed("no ',' after the media type".into()));
    };
    if !header.ends_with(";base64") {
        return Err(UriRefusal::Malformed("only base64 data URIs are supported".into()));
    }
    base64::engine::general_purpose::STANDARD
        .decode(payload.trim())
        .map_err(|e| UriRefusal::Malformed(format!("bad base64: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(json: &str) -> Result<Document<'_>, GltfError> {
        let container = Container { json: json.as_bytes(), bin: None };
        Document::parse(container, &Limits::default(), &mut Vec::new())
    }

    #[test]
    fn data_uri_buffer_is_decoded() {
        let doc = parse(r#"{"asset":{"version":"2.0"},"buffers":[{"byteLength":3,"uri":"data:application/octet-stream;base64,AQID"}]}"#)
            .expect("valid");
        assert_eq!(&*doc.buffers[0], &[1, 2, 3]);
    }

    #[test]
    fn external_uris_are_refused_and_named() {
        for uri in ["file:///etc/passwd", "mesh.bin", "http://example.com/a.bin", "../secret.bin"] {
            let json = format!(
                r#"{{"asset":{{"version":"2.0"}},"buffers":[{{"byteLength":3,"uri":"{uri}"}}]}}"#
            );
            let err = parse(&json).err().expect("refused");
            assert_eq!(err, GltfError::ExternalUri { what: "buffer 0".into(), uri: uri.into() });
        }
    }

    #[test]
    fn buffer_shorter_than_declared() {
        let err = parse(
            r#"{"asset":{"version":"2.0"},"buffers":[{"byteLength":4,"uri":"data:;base64,AQID"}]}"#,
        )
        .err();
        assert_eq!(err, Some(GltfError::BufferTooShort { buffer_idx: 0, declared: 4, actual: 3 }));
    }

    #[test]
    fn invalid_json_reports_line_and_column() {
        let err = parse("{\n\"asset\": [}").err().expect("invalid");
        assert!(matches!(err, GltfError::Json { line: 2, .. }), "{err}");
    }

    #[test]
    fn out_of_range_position_index_is_an_error_not_a_panic() {
        let json = r#"{"asset":{"version":"2.0"},"meshes":[{"primitives":[{"attributes":{"POSITION":5}}]}]}"#;
        assert!(matches!(parse(json), Err(GltfError::Invalid { .. })));
    }

    #[test]
    fn validation_errors_name_the_path() {
        let json = r#"{"asset":{"version":"2.0"},"nodes":[{"mesh":3}]}"#;
        let Err(GltfError::Invalid { path, problem }) = parse(json) else {
            panic!("expected invalid")
        };
        assert_eq!(path, "nodes[0].mesh");
        assert_eq!(problem, "index out of range");
    }

    #[test]
    fn geometry_extensions_are_refused_material_ones_ignored() {
        let json =
            r#"{"asset":{"version":"2.0"},"extensionsRequired":["KHR_draco_mesh_compression"]}"#;
        assert!(matches!(parse(json), Err(GltfError::UnsupportedExtension { .. })));
        let json = r#"{"asset":{"version":"2.0"},"extensionsRequired":["KHR_materials_unlit"]}"#;
        let mut warnings = Vec::new();
        let container = Container { json: json.as_bytes(), bin: None };
        assert!(Document::parse(container, &Limits::default(), &mut warnings).is_ok());
        assert_eq!(warnings.len(), 1);
    }
}
