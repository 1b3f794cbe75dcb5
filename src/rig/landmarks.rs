//! Landmarks: named points on a surface, read from the landmark JSON and resolved to
//! scene positions on the mesh they belong to.
//!
//! The file format is `{"landmarks": [{"name": .., "vertex": i} | {"name": ..,
//! "position": [x, y, z]} | {"name": .., "triangle": t, "barycentric": [u, v, w]}]}`,
//! with an optional top-level `"units"` naming the length unit of the model's scene
//! (`m`, `cm`, `mm`, `in`, `ft`, or the words: `metres`, `centimeters`, ...; see
//! [`LengthUnit::parse`]) and an optional `"mesh"` naming the mesh node the landmarks are
//! on (it chooses the target mesh, or the source's skin, in a file with several,
//! [`Landmarks::mesh`]); other
//! top-level keys (`space`) are allowed and ignored. An unknown unit is refused rather
//! than ignored: a declared unit scales the transferred shapes, so guessing would be
//! worse than saying no. Positions are
//! in the model's scene (world) coordinates. An entry may carry several forms; resolution
//! prefers `vertex`, then `triangle`, then `position`, because an index is exact on the
//! mesh while a position may have been rounded by the tool that wrote it.
//!
//! Invariants of [`Landmarks`]: names are unique and non-empty, every entry has at least
//! one form, every number is finite.

use crate::geometry::math::{MAX_COORDINATE_ABS, Point3};
use crate::rig::NamedPoint;

/// Where one landmark sits, as given in the file.
#[derive(Debug, Clone, PartialEq)]
pub struct LandmarkSpec {
    pub name: String,
    pub vertex: Option<u32>,
    pub triangle: Option<(u32, [f32; 3])>,
    pub position: Option<Point3>,
}

/// A validated landmark set (see the module invariants).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Landmarks {
    pub entries: Vec<LandmarkSpec>,
    /// The scene's length unit, when the file declares one.
    pub units: Option<LengthUnit>,
    /// The mesh the landmarks are on, when the file names one (`"mesh": "Face"`): it
    /// chooses among a target file's several mesh nodes when no `target_mesh` is given,
    /// and among a source's several skinned meshes when no `skin_mesh` is.
    pub mesh: Option<String>,
}

/// A length unit a landmark file may declare for its model's scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LengthUnit {
    Metre,
    Centimetre,
    Millimetre,
    Inch,
    Foot,
}

impl LengthUnit {
    /// Every unit a file may declare.
    pub const ALL: [Self; 5] =
        [Self::Metre, Self::Centimetre, Self::Millimetre, Self::Inch, Self::Foot];

    /// Reads a unit name: the symbol or the word, singular or plural, either spelling,
    /// any case (`"cm"`, `"Centimeters"`, `"centimetre"`).
    #[must_use]
    pub fn parse(name: &str) -> Option<Self> {
        let n = name.trim().to_ascii_lowercase();
        // Plurals only for the words: "ms" is not metres.
        let word = if n.len() > 2 { n.strip_suffix('s').unwrap_or(&n) } else { &n };
        Some(match word {
            "m" | "metre" | "meter" => Self::Metre,
            "cm" | "centimetre" | "centimeter" => Self::Centimetre,
            "mm" | "millimetre" | "millimeter" => Self::Millimetre,
            "in" | "inch" | "inche" => Self::Inch,
            "ft" | "foot" | "feet" => Self::Foot,
            _ => return None,
        })
    }

    /// The unit's symbol (`"cm"`), as a file may declare it.
    #[must_use]
    pub fn symbol(self) -> &'static str {
        match self {
            Self::Metre => "m",
            Self::Centimetre => "cm",
            Self::Millimetre => "mm",
            Self::Inch => "in",
            Self::Foot => "ft",
        }
    }

    /// How many metres one unit is.
    #[must_use]
    pub fn metres(self) -> f64 {
        match self {
            Self::Metre => 1.0,
            Self::Centimetre => 0.01,
            Self::Millimetre => 0.001,
            Self::Inch => 0.0254,
            Self::Foot => 0.3048,
        }
    }
}

/// Why a landmark file or one of its entries cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LandmarkError {
    #[error("landmark file is not valid JSON of the expected shape: {0}")]
    Json(String),
    #[error("landmark {index} has an empty name")]
    EmptyName { index: usize },
    #[error("landmark name {name:?} appears twice (entries {first} and {second})")]
    DuplicateName { name: String, first: usize, second: usize },
    #[error(
        "landmark {name:?} has none of \"vertex\", \"triangle\" + \"barycentric\" or \"position\""
    )]
    NoLocation { name: String },
    #[error("landmark {name:?} has a \"triangle\" without \"barycentric\" (or the reverse)")]
    IncompleteTriangle { name: String },
    #[error("landmark {name:?} has a non-finite {what}")]
    NonFinite { name: String, what: &'static str },
    #[error("landmark {name:?} has a position coordinate beyond ±{limit}, which no mesh may have")]
    CoordinateTooLarge { name: String, limit: f32 },
    #[error("landmark {name:?} has barycentric coordinates {bary:?} that do not sum to 1")]
    BadBarycentric { name: String, bary: [f32; 3] },
    #[error(
        "landmark {name:?} uses vertex {vertex_idx}, but the {mesh} mesh has {n_vertices} vertices"
    )]
    VertexOutOfRange { name: String, vertex_idx: u32, n_vertices: usize, mesh: String },
    #[error(
        "landmark {name:?} uses triangle {triangle_idx}, but the {mesh} mesh has {n_triangles} triangles"
    )]
    TriangleOutOfRange { name: String, triangle_idx: u32, n_triangles: usize, mesh: String },
    #[error(
        "the landmark file declares \"units\": {units:?}, which is not a known length unit (m, cm, mm, in, ft)"
    )]
    UnknownUnits { units: String },
    #[error("the landmark file has {count} landmarks, more than the limit of {limit}")]
    TooMany { count: usize, limit: usize },
}

/// Most landmark sets have tens of points; a million is a malformed file, not a rig.
pub const MAX_LANDMARKS: usize = 100_000;

#[derive(serde::Deserialize)]
struct FileDto {
    landmarks: Vec<EntryDto>,
    #[serde(default)]
    units: Option<String>,
    /// Any JSON: only a string names a mesh (older files may carry other values here).
    #[serde(default)]
    mesh: Option<serde_json::Value>,
}

#[derive(serde::Deserialize)]
struct EntryDto {
    name: String,
    #[serde(default)]
    vertex: Option<u32>,
    #[serde(default)]
    triangle: Option<u32>,
    #[serde(default)]
    barycentric: Option<[f32; 3]>,
    #[serde(default)]
    position: Option<[f64; 3]>,
}

impl Landmarks {
    /// Whether every entry names a vertex or a triangle, so that it lies on its mesh
    /// whatever its `position` says (resolution prefers those).
    #[must_use]
    pub fn all_on_mesh(&self) -> bool {
        self.entries.iter().all(|e| e.vertex.is_some() || e.triangle.is_some())
    }

    /// Parses and validates a landmark JSON document.
    ///
    /// # Errors
    /// [`LandmarkError`] naming the entry that is malformed.
    pub fn from_json(bytes: &[u8]) -> Result<Self, LandmarkError> {
        let dto: FileDto =
            serde_json::from_slice(bytes).map_err(|e| LandmarkError::Json(e.to_string()))?;
        if dto.landmarks.len() > MAX_LANDMARKS {
            return Err(LandmarkError::TooMany {
                count: dto.landmarks.len(),
                limit: MAX_LANDMARKS,
            });
        }
        let units = match dto.units {
            Some(name) => {
                Some(LengthUnit::parse(&name).ok_or(LandmarkError::UnknownUnits { units: name })?)
            }
            None => None,
        };
        let mut seen = std::collections::HashMap::new();
        let mut entries = Vec::with_capacity(dto.landmarks.len());
        for (index, e) in dto.landmarks.into_iter().enumerate() {
            if e.name.trim().is_empty() {
                return Err(LandmarkError::EmptyName { index });
            }
            if let Some(first) = seen.insert(e.name.clone(), index) {
                return Err(LandmarkError::DuplicateName { name: e.name, first, second: index });
            }
            entries.push(validate_entry(e)?);
        }
        let mesh = match dto.mesh {
            Some(serde_json::Value::String(name)) if !name.trim().is_empty() => Some(name),
            _ => None,
        };
        Ok(Self { entries, units, mesh })
    }

    /// Scene positions of every landmark on a mesh (`mesh` names it in messages).
    ///
    /// # Errors
    /// [`LandmarkError`] when a vertex or triangle index is outside the mesh.
    pub fn resolve(
        &self,
        positions: &[Point3],
        triangles: &[[u32; 3]],
        mesh: &str,
    ) -> Result<Vec<NamedPoint>, LandmarkError> {
        self.entries.iter().map(|e| resolve_one(e, positions, triangles, mesh)).collect()
    }

    /// For every entry that names a vertex or a triangle *and* gives a position, how far
    /// apart the two are, with its name: `resolved` is [`Landmarks::resolve`]'s answer for
    /// this set (same order). Both forms should be one point; far apart, the indices are
    /// probably another mesh's vertex order (resolution uses them, not the position).
    #[must_use]
    pub fn index_position_gaps<'a>(&'a self, resolved: &[NamedPoint]) -> Vec<(&'a str, f32)> {
        self.entries
            .iter()
            .zip(resolved)
            .filter(|(e, _)| e.vertex.is_some() || e.triangle.is_some())
            .filter_map(|(e, r)| Some((e.name.as_str(), (e.position? - r.position).norm())))
            .collect()
    }
}

fn validate_entry(e: EntryDto) -> Result<LandmarkSpec, LandmarkError> {
    let name = e.name;
    let triangle = match (e.triangle, e.barycentric) {
        (Some(t), Some(b)) => {
            if b.iter().any(|x| !x.is_finite()) {
                return Err(LandmarkError::NonFinite { name, what: "barycentric" });
            }
            let sum: f32 = b.iter().sum();
            if (sum - 1.0).abs() > 1e-3 || b.iter().any(|&x| x < -1e-3) {
                return Err(LandmarkError::BadBarycentric { name, bary: b });
            }
            Some((t, b))
        }
        (None, None) => None,
        _ => return Err(LandmarkError::IncompleteTriangle { name }),
    };
    let position = match e.position {
        Some(p) if p.iter().any(|x| !x.is_finite()) => {
            return Err(LandmarkError::NonFinite { name, what: "position" });
        }
        // The meshes' own bound: a landmark beyond it cannot lie on any mesh, and its
        // square would overflow the warp's arithmetic.
        Some(p) if p.iter().any(|x| x.abs() > f64::from(MAX_COORDINATE_ABS)) => {
            return Err(LandmarkError::CoordinateTooLarge { name, limit: MAX_COORDINATE_ABS });
        }
        Some([x, y, z]) => Some(Point3::new(x as f32, y as f32, z as f32)),
        None => None,
    };
    if e.vertex.is_none() && triangle.is_none() && position.is_none() {
        return Err(LandmarkError::NoLocation { name });
    }
    Ok(LandmarkSpec { name, vertex: e.vertex, triangle, position })
}

fn resolve_one(
    e: &LandmarkSpec,
    positions: &[Point3],
    triangles: &[[u32; 3]],
    mesh: &str,
) -> Result<NamedPoint, LandmarkError> {
    let named = |position| Ok(NamedPoint { name: e.name.clone(), position });
    if let Some(vertex_idx) = e.vertex {
        return match positions.get(vertex_idx as usize) {
            Some(&p) => named(p),
            None => Err(LandmarkError::VertexOutOfRange {
                name: e.name.clone(),
                vertex_idx,
                n_vertices: positions.len(),
                mesh: mesh.to_owned(),
            }),
        };
    }
    if let Some((triangle_idx, bary)) = e.triangle {
        let Some(tri) = triangles.get(triangle_idx as usize) else {
            return Err(LandmarkError::TriangleOutOfRange {
                name: e.name.clone(),
                triangle_idx,
                n_triangles: triangles.len(),
                mesh: mesh.to_owned(),
            });
        };
        let mut p = Point3::origin();
        for (corner, w) in tri.iter().zip(bary) {
            // Triangles come from a validated mesh, so corner indices are in range.
            p.coords += positions[*corner as usize].coords * w;
        }
        return named(p);
    }
    match e.position {
        Some(p) => named(p),
        None => Err(LandmarkError::NoLocation { name: e.name.clone() }),
    }
}

/// Landmarks matched by name between source and target.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LandmarkPairs {
    /// Names present on both sides, in source-file order.
    pub names: Vec<String>,
    pub source: Vec<Point3>,
    pub target: Vec<Point3>,
    /// Names present on one side only: reported and ignored.
    pub source_only: Vec<String>,
    pub target_only: Vec<String>,
}

/// Pairs landmarks by name.
#[must_use]
pub fn pair_by_name(source: &[NamedPoint], target: &[NamedPoint]) -> LandmarkPairs {
    let target_by_name: std::collections::HashMap<&str, &NamedPoint> =
        target.iter().map(|t| (t.name.as_str(), t)).collect();
    let mut pairs = LandmarkPairs::default();
    for s in source {
        match target_by_name.get(s.name.as_str()) {
            Some(t) => {
                pairs.names.push(s.name.clone());
                pairs.source.push(s.position);
                pairs.target.push(t.position);
            }
            None => pairs.source_only.push(s.name.clone()),
        }
    }
    let source_names: std::collections::HashSet<&str> =
        source.iter().map(|s| s.name.as_str()).collect();
    pairs.target_only = target
        .iter()
        .filter(|t| !source_names.contains(t.name.as_str()))
        .map(|t| t.name.clone())
        .collect();
    pairs
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad() -> (Vec<Point3>, Vec<[u32; 3]>) {
        let p = vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
            Point3::new(1.0, 1.0, 0.0),
        ];
        (p, vec![[0, 1, 2], [1, 3, 2]])
    }

    #[test]
    fn vertex_wins_over_position_and_triangle_over_position() {
        let json = br#"{"units":"m","landmarks":[
            {"name":"a","vertex":3,"position":[9,9,9]},
            {"name":"b","triangle":0,"barycentric":[0,0.5,0.5],"position":[9,9,9]},
            {"name":"c","position":[0.25,0.5,0]}]}"#;
        let lm = Landmarks::from_json(json).expect("valid file");
        let (p, t) = quad();
        let r = lm.resolve(&p, &t, "source").expect("resolves");
        assert_eq!(r[0].position, Point3::new(1.0, 1.0, 0.0));
        assert_eq!(r[1].position, Point3::new(0.5, 0.5, 0.0));
        assert_eq!(r[2].position, Point3::new(0.25, 0.5, 0.0));
    }

    #[test]
    fn only_vertices_and_triangles_are_on_the_mesh_by_construction() {
        let on = br#"{"landmarks":[{"name":"a","vertex":3,"position":[9,9,9]},
            {"name":"b","triangle":0,"barycentric":[0,0.5,0.5]}]}"#;
        assert!(Landmarks::from_json(on).expect("valid").all_on_mesh());
        let off = br#"{"landmarks":[{"name":"a","vertex":3},{"name":"c","position":[0,0,0]}]}"#;
        assert!(!Landmarks::from_json(off).expect("valid").all_on_mesh());
    }

    #[test]
    fn gaps_between_an_index_and_a_position_are_measured_where_both_are_given() {
        let json = br#"{"landmarks":[
            {"name":"a","vertex":3,"position":[1,1,0.5]},
            {"name":"b","triangle":0,"barycentric":[0,0.5,0.5],"position":[0.5,0.5,0]},
            {"name":"c","position":[0.25,0.5,0]},
            {"name":"d","vertex":0}]}"#;
        let lm = Landmarks::from_json(json).expect("valid file");
        let (p, t) = quad();
        let resolved = lm.resolve(&p, &t, "target").expect("resolves");
        assert_eq!(lm.index_position_gaps(&resolved), [("a", 0.5), ("b", 0.0)]);
    }

    #[test]
    fn declared_units_are_read_in_any_common_spelling() {
        let units = |u: &str| {
            let json = format!(r#"{{"units":"{u}","landmarks":[{{"name":"a","vertex":1}}]}}"#);
            Landmarks::from_json(json.as_bytes()).expect("valid file").units
        };
        assert_eq!(units("m"), Some(LengthUnit::Metre));
        assert_eq!(units("Centimeters"), Some(LengthUnit::Centimetre));
        assert_eq!(units(" mm "), Some(LengthUnit::Millimetre));
        assert_eq!(units("inches"), Some(LengthUnit::Inch));
        assert_eq!(units("feet"), Some(LengthUnit::Foot));
        let none = Landmarks::from_json(br#"{"landmarks":[{"name":"a","vertex":1}]}"#);
        assert_eq!(none.expect("valid file").units, None);
        assert!((LengthUnit::Inch.metres() / LengthUnit::Millimetre.metres() - 25.4).abs() < 1e-9);
    }

    #[test]
    fn a_file_may_name_the_mesh_its_landmarks_are_on() {
        let mesh = |json: &str| Landmarks::from_json(json.as_bytes()).expect("valid file").mesh;
        assert_eq!(
            mesh(r#"{"mesh":"Face","landmarks":[{"name":"a","vertex":1}]}"#).as_deref(),
            Some("Face")
        );
        // Only a name names a mesh: other values, as older tools wrote, are ignored.
        assert_eq!(mesh(r#"{"mesh":3,"landmarks":[{"name":"a","vertex":1}]}"#), None);
        assert_eq!(mesh(r#"{"mesh":" ","landmarks":[{"name":"a","vertex":1}]}"#), None);
        assert_eq!(mesh(r#"{"landmarks":[{"name":"a","vertex":1}]}"#), None);
    }

    #[test]
    fn malformed_entries_are_named() {
        let cases: &[(&[u8], &str)] = &[
            (
                br#"{"landmarks":[{"name":"a","vertex":1},{"name":"a","vertex":2}]}"#,
                "appears twice",
            ),
            (br#"{"landmarks":[{"name":"a"}]}"#, "has none of"),
            (br#"{"landmarks":[{"name":"","vertex":1}]}"#, "empty name"),
            (br#"{"landmarks":[{"name":"a","triangle":1}]}"#, "without"),
            (br#"{"landmarks":[{"name":"a","triangle":1,"barycentric":[1,1,1]}]}"#, "do not sum"),
            (br#"{"landmarks":[{"name":"a","vertex":-1}]}"#, "not valid JSON"),
            (br#"[1,2]"#, "not valid JSON"),
            (br#"{"units":"furlong","landmarks":[{"name":"a","vertex":1}]}"#, "\"furlong\""),
            (br#"{"units":"ms","landmarks":[{"name":"a","vertex":1}]}"#, "not a known length"),
            (br#"{"units":3,"landmarks":[{"name":"a","vertex":1}]}"#, "not valid JSON"),
            (br#"{"landmarks":[{"name":"a","position":[0,-2e8,0]}]}"#, "\"a\" has a position"),
            (br#"{"landmarks":[{"name":"a","position":[1e30,0,0]}]}"#, "beyond ±100000000"),
        ];
        for (json, expect) in cases {
            let err = Landmarks::from_json(json).expect_err("must be rejected").to_string();
            assert!(err.contains(expect), "{err:?} should contain {expect:?}");
        }
    }

    #[test]
    fn out_of_range_indices_are_rejected_at_resolution() {
        let (p, t) = quad();
        let lm =
            Landmarks::from_json(br#"{"landmarks":[{"name":"a","vertex":4}]}"#).expect("valid");
        let err = lm.resolve(&p, &t, "target").expect_err("vertex 4 is out of range");
        assert!(matches!(
            err,
            LandmarkError::VertexOutOfRange { vertex_idx: 4, n_vertices: 4, .. }
        ));
        let lm = Landmarks::from_json(
            br#"{"landmarks":[{"name":"a","triangle":2,"barycentric":[1,0,0]}]}"#,
        )
        .expect("valid");
        assert!(matches!(
            lm.resolve(&p, &t, "target"),
            Err(LandmarkError::TriangleOutOfRange { .. })
        ));
    }

    #[test]
    fn pairs_by_name_and_reports_one_sided_names() {
        let np = |name: &str, x: f32| NamedPoint {
            name: name.into(),
            position: Point3::new(x, 0.0, 0.0),
        };
        let pairs = pair_by_name(
            &[np("a", 1.0), np("b", 2.0), np("c", 3.0)],
            &[np("c", 30.0), np("a", 10.0), np("z", 0.0)],
        );
        assert_eq!(pairs.names, ["a", "c"]);
        assert_eq!(pairs.target[1].x, 30.0);
        assert_eq!(pairs.source_only, ["b"]);
        assert_eq!(pairs.target_only, ["z"]);
    }
}
