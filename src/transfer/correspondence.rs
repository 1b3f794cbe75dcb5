//! Stage 3: where each target vertex sits on the stuck source surface (§5.5).
//!
//! "For each surface vertex f_i, we find its closest point on R_S|_F": the source
//! topology with the stuck positions, indexed by a BVH. The result, a source triangle
//! and barycentric coordinates per target vertex, is the one correspondence that
//! attributes, weights and shapes are all carried by.

use crate::geometry::bvh::MeshBvh;
use crate::geometry::closest::SurfacePoint;
use crate::geometry::mesh::{MeshError, TriMesh};
use crate::transfer::Report;
use crate::transfer::report::Summary;
use crate::transfer::stick::Stuck;

/// Per target vertex, its point on the stuck source surface.
pub struct Correspondence {
    pub hits: Vec<SurfacePoint>,
    /// Source triangles, to turn a hit into corner indices.
    pub source_triangles: Vec<[u32; 3]>,
}

impl Correspondence {
    /// Source corner indices and barycentric weights of target vertex `vertex_idx`.
    #[must_use]
    pub fn corners(&self, vertex_idx: usize) -> ([u32; 3], [f32; 3]) {
        let hit = &self.hits[vertex_idx];
        (self.source_triangles[hit.triangle as usize], hit.bary)
    }
}

/// Locates every target vertex on the stuck source surface.
///
/// # Errors
/// Only if the stuck positions are not finite (a broken earlier stage).
pub fn locate(
    source_mesh: &TriMesh,
    stuck: &Stuck,
    target_mesh: &TriMesh,
    report: &mut Report,
) -> Result<Correspondence, MeshError> {
    let stuck_mesh = source_mesh.with_positions(stuck.positions.clone())?;
    let bvh = MeshBvh::build(&stuck_mesh);
    let hits = bvh.closest_points(&stuck_mesh, target_mesh.positions());
    let d: Vec<f64> = hits.iter().map(|h| f64::from(h.distance)).collect();
    report.correspondence.n_target_vertices = hits.len();
    report.correspondence.distance = Summary::of(&d);
    Ok(Correspondence { hits, source_triangles: source_mesh.triangles().to_vec() })
}
