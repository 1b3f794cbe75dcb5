//! Wavefront OBJ targets: positions and polygon faces, nothing else.
//!
//! Guarantees of [`read_obj`]:
//! - the target's vertices are the `v` lines in file order (`w` and vertex colours after
//!   `x y z` are ignored), each finite;
//! - `f` corners may be `v`, `v/vt`, `v//vn` or `v/vt/vn`, with positive (1-based) or
//!   negative (relative) indices; only the position index is used. Polygons are
//!   fan-triangulated from their first corner;
//! - an index of 0, a negative index reaching before the first vertex, or a positive index
//!   past the last vertex of the file fails with the line number;
//! - `o`, `g`, `s`, `usemtl`, `mtllib` (never opened), `vt`, `vn`, `vp`, `l`, `p` and
//!   comments are ignored; other keywords are ignored with one warning per keyword;
//! - vertex and triangle counts are checked against [`Limits`] as they grow;
//! - a file without faces fails with [`GltfError::NoTriangles`].
//!
//! The surface is named after the first `o` (else `g`) statement, else `obj`.

use std::collections::BTreeMap;

use super::GltfError;
use super::limits::{self, Limits};
use crate::geometry::math::Point3;
use crate::rig::SurfaceMesh;

/// Keywords that are valid OBJ but carry nothing a target needs.
const IGNORED_KEYWORDS: &[&str] =
    &["o", "g", "s", "usemtl", "mtllib", "vt", "vn", "vp", "l", "p", "usemap", "maplib"];

/// True when the bytes look like OBJ text: no NUL byte and a `v` statement.
pub(crate) fn looks_like_obj(bytes: &[u8]) -> bool {
    !bytes.contains(&0)
        && bytes.split(|&b| b == b'\n').any(|line| {
            let line = line.trim_ascii_start();
            line.len() > 1 && line[0] == b'v' && line[1].is_ascii_whitespace()
        })
}

/// A positive face index that refers past the vertices read so far, checked at the end.
struct ForwardReference {
    line: usize,
    index: i64,
}

#[derive(Default)]
struct ObjBuilder {
    positions: Vec<Point3>,
    triangles: Vec<[u32; 3]>,
    object_name: Option<String>,
    group_name: Option<String>,
    forward: Vec<ForwardReference>,
    unknown: BTreeMap<String, usize>,
}

/// Parses an OBJ file into a target surface (no normals, no passthrough attributes).
///
/// # Errors
/// [`GltfError::ObjSyntax`] or [`GltfError::ObjFaceIndex`] with the line number,
/// [`GltfError::LimitExceeded`], or [`GltfError::NoTriangles`].
pub(crate) fn read_obj(
    bytes: &[u8],
    limits: &Limits,
) -> Result<(SurfaceMesh, Vec<String>), GltfError> {
    let mut b = ObjBuilder::default();
    for (line_idx, raw) in bytes.split(|&c| c == b'\n').enumerate() {
        b.statement(line_idx + 1, raw, limits)?;
    }
    b.finish()
}

impl ObjBuilder {
    fn statement(&mut self, line: usize, raw: &[u8], limits: &Limits) -> Result<(), GltfError> {
        let syntax = |message: &str| GltfError::ObjSyntax { line, message: message.to_owned() };
        let text = std::str::from_utf8(raw).map_err(|_| syntax("not valid UTF-8"))?;
        let text = text.split('#').next().unwrap_or("").trim();
        if text.ends_with('\\') {
            return Err(syntax("line continuation ('\\') is not supported"));
        }
        let mut fields = text.split_ascii_whitespace();
        let Some(keyword) = fields.next() else { return Ok(()) };
        match keyword {
            "v" => self.vertex(line, fields, limits),
            "f" => self.face(line, fields, limits),
            "o" => {
                self.object_name.get_or_insert_with(|| fields.collect::<Vec<_>>().join(" "));
                Ok(())
            }
            "g" => {
                self.group_name.get_or_insert_with(|| fields.collect::<Vec<_>>().join(" "));
                Ok(())
            }
            k if IGNORED_KEYWORDS.contains(&k) => Ok(()),
            k => {
                *self.unknown.entry(k.to_owned()).or_default() += 1;
                Ok(())
            }
        }
    }

    fn vertex<'t>(
        &mut self,
        line: usize,
        fields: impl Iterator<Item = &'t str>,
        limits: &Limits,
    ) -> Result<(), GltfError> {
        let mut xyz = [0.0f32; 3];
        let mut n = 0;
        for (slot, field) in xyz.iter_mut().zip(fields) {
            let value: f32 = field.parse().map_err(|_| GltfError::ObjSyntax {
                line,
                message: format!("vertex coordinate {field:?} is not a number"),
            })?;
            if !value.is_finite() {
                return Err(GltfError::ObjSyntax {
                    line,
                    message: "vertex coordinate is not finite".into(),
                });
            }
            *slot = value;
            n += 1;
        }
        if n < 3 {
            return Err(GltfError::ObjSyntax {
                line,
                message: format!("vertex has {n} coordinates, expected 3"),
            });
        }
        self.positions.push(Point3::new(xyz[0], xyz[1], xyz[2]));
        limits::check("vertex count of the OBJ", self.positions.len() as u64, limits.max_vertices)
    }

    fn face<'t>(
        &mut self,
        line: usize,
        fields: impl Iterator<Item = &'t str>,
        limits: &Limits,
    ) -> Result<(), GltfError> {
        let corners =
            fields.map(|corner| self.corner(line, corner)).collect::<Result<Vec<u32>, _>>()?;
        if corners.len() < 3 {
            return Err(GltfError::ObjSyntax {
                line,
                message: format!("face has {} corners, at least 3 are needed", corners.len()),
            });
        }
        for i in 1..corners.len() - 1 {
            self.triangles.push([corners[0], corners[i], corners[i + 1]]);
        }
        limits::check(
            "triangle count of the OBJ",
            self.triangles.len() as u64,
            limits.max_triangles,
        )
    }

    /// The 0-based position index of one face corner (`v`, `v/vt`, `v//vn`, `v/vt/vn`).
    fn corner(&mut self, line: usize, corner: &str) -> Result<u32, GltfError> {
        let position = corner.split('/').next().unwrap_or("");
        let index: i64 = position.parse().map_err(|_| GltfError::ObjSyntax {
            line,
            message: format!("face corner {corner:?} does not start with a vertex index"),
        })?;
        let n_vertices = self.positions.len();
        let out_of_range = || GltfError::ObjFaceIndex { line, index, n_vertices };
        let resolved = match index {
            0 => return Err(out_of_range()),
            i if i < 0 => {
                (n_vertices as i64).checked_add(i).filter(|&r| r >= 0).ok_or_else(out_of_range)?
            }
            i => i - 1,
        };
        if resolved >= n_vertices as i64 {
            // OBJ readers commonly accept vertices defined after the face; check at the end.
            self.forward.push(ForwardReference { line, index });
        }
        u32::try_from(resolved).map_err(|_| out_of_range())
    }

    fn finish(self) -> Result<(SurfaceMesh, Vec<String>), GltfError> {
        let n_vertices = self.positions.len();
        if let Some(bad) = self.forward.iter().find(|f| f.index as usize > n_vertices) {
            return Err(GltfError::ObjFaceIndex { line: bad.line, index: bad.index, n_vertices });
        }
        let name = self
            .object_name
            .or(self.group_name)
            .filter(|n| !n.is_empty())
            .unwrap_or_else(|| "obj".into());
        if self.triangles.is_empty() {
            return Err(GltfError::NoTriangles { mesh: name });
        }
        let warnings = self
            .unknown
            .iter()
            .map(|(keyword, count)| {
                format!("OBJ: ignored {count} statements with unknown keyword {keyword:?}")
            })
            .collect();
        let surface = SurfaceMesh {
            name,
            positions: self.positions,
            normals: None,
            triangles: self.triangles,
            passthrough: vec![],
        };
        Ok((surface, warnings))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str) -> Result<(SurfaceMesh, Vec<String>), GltfError> {
        read_obj(text.as_bytes(), &Limits::default())
    }

    #[test]
    fn every_corner_form_and_polygon_fans() {
        let (mesh, warnings) = read(
            "# comment\nmtllib x.mtl\no Face\nv 0 0 0\nv 1 0 0 1.0\nv 1 1 0 0.5 0.5 0.5\nv 0 1 0\nvt 0 0\nvn 0 0 1\n\
             usemtl skin\ns 1\nf 1 2/1 3//1 4/1/1\n",
        )
        .expect("valid");
        assert_eq!(mesh.name, "Face");
        assert_eq!(mesh.positions.len(), 4);
        assert_eq!(mesh.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        assert!(warnings.is_empty(), "{warnings:?}");
    }

    #[test]
    fn negative_indices_are_relative() {
        let (mesh, _) = read("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\r\n").expect("valid");
        assert_eq!(mesh.triangles, vec![[0, 1, 2]]);
    }

    #[test]
    fn bad_face_index_names_the_line() {
        let err = read("v 0 0 0\nv 1 0 0\nv 0 1 0\n\nf 1 2 7\n").expect_err("index 7");
        assert_eq!(err, GltfError::ObjFaceIndex { line: 5, index: 7, n_vertices: 3 });
        assert!(err.to_string().starts_with("OBJ line 5:"), "{err}");
        assert_eq!(
            read("v 0 0 0\nf 0 1 1\n").expect_err("zero"),
            GltfError::ObjFaceIndex { line: 2, index: 0, n_vertices: 1 }
        );
        assert!(matches!(
            read("v 0 0 0\nf -2 1 1\n"),
            Err(GltfError::ObjFaceIndex { line: 2, index: -2, .. })
        ));
    }

    #[test]
    fn syntax_errors_name_the_line() {
        assert!(matches!(read("v 0 zero 0\n"), Err(GltfError::ObjSyntax { line: 1, .. })));
        assert!(matches!(read("v 0 0\n"), Err(GltfError::ObjSyntax { line: 1, .. })));
        assert!(matches!(
            read("v 0 0 0\nv 1 0 0\nf 1 2\n"),
            Err(GltfError::ObjSyntax { line: 3, .. })
        ));
        assert!(matches!(read("v nan 0 0\n"), Err(GltfError::ObjSyntax { line: 1, .. })));
    }

    #[test]
    fn forward_references_are_allowed() {
        let (mesh, _) = read("f 1 2 3\nv 0 0 0\nv 1 0 0\nv 0 1 0\n").expect("valid");
        assert_eq!(mesh.triangles.len(), 1);
    }

    #[test]
    fn no_faces_means_no_triangles_and_unknown_keywords_warn() {
        assert_eq!(read("v 0 0 0\n"), Err(GltfError::NoTriangles { mesh: "obj".into() }));
        let (_, warnings) =
            read("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\ncurv 0 1\ncurv 1 2\n").expect("valid");
        assert_eq!(
            warnings,
            vec!["OBJ: ignored 2 statements with unknown keyword \"curv\"".to_owned()]
        );
    }

    #[test]
    fn detection() {
        assert!(looks_like_obj(b"# x\nv 1 2 3\n"));
        assert!(!looks_like_obj(b"vt 1 2\n"));
        assert!(!looks_like_obj(b"v 1 2 3\0"));
    }
}
