//! Stage 2, first step (beyond the paper): `orient_target`, a target wound inside out.
//!
//! Every normal test downstream (the trust test of `refine`, `stk` and `relax`, the
//! border pairs, the facing test of the correspondence) compares the warped skin's
//! normals with the target's. A target whose triangles wind inward (an OBJ from a tool
//! with the other convention, a scan whose normals point into the head) fails all of
//! them: every match is refused and the skin never reaches the surface (on an inverted
//! ICT face, 98 % of the skin kept off it and shape error ×6).
//!
//! The vote: about [`SAMPLES`] skin vertices, evenly strided, each warped by the landmark
//! TPS and matched to its closest target point within `match_max_distance`; a match
//! votes when the two normals are within 60° of parallel or of antiparallel (creases and
//! silhouettes abstain). When more votes say "antiparallel" than "parallel", the pipeline
//! matches against the target with every triangle's winding reversed. The output keeps
//! the input's own triangles (rigtransfer does not change the geometry it was given), and
//! the report says so in a warning.
//!
//! Before the vote, triangles wound against their neighbours (a scan or a cleanup tool
//! that left faces flipped) are turned to agree with the rest of their piece of surface
//! ([`TriMesh::consistently_wound`], `orientation.rewound` in the report, with a
//! warning): each flipped face's normal points into the head, so the trust test refused
//! every match on it and the vertex normals around it cancelled. Measured on dev_permuted
//! with a random 10 % / 30 % of its faces flipped: shape error 0.0494 / 0.0957 without
//! it, 0.0434 (the clean file's) with it. The vote then turns the whole surface when it
//! faces inward; pieces joined only by non-manifold edges are wound each by its own
//! majority.

use rayon::prelude::*;
use serde::Serialize;

use crate::geometry::bvh::MeshBvh;
use crate::geometry::math::Point3;
use crate::geometry::mesh::TriMesh;
use crate::transfer::refine::skin_normals;

/// About this many skin vertices vote.
pub const SAMPLES: usize = 1000;

/// A match votes when its normals' |cos| is at least this (within 60° of either side).
const DECISIVE_COS: f32 = 0.5;

/// What the orientation vote found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
pub struct OrientationReport {
    /// Matches whose normals agree (the target faces the way the warped skin does).
    pub facing: usize,
    /// Matches whose normals point opposite ways.
    pub facing_away: usize,
    /// Whether the pipeline matched against the reversed winding.
    pub flipped: bool,
    /// Triangles turned over to agree with their neighbours before the vote.
    pub rewound: usize,
}

/// The vote of the warped skin (`warped`, the source mesh's vertices under the landmark
/// warp) on `target`, whose BVH is `bvh`; matches farther than `max_distance` do not vote.
#[must_use]
pub fn vote(
    source_mesh: &TriMesh,
    warped: &[Point3],
    target: &TriMesh,
    bvh: &MeshBvh,
    max_distance: f32,
) -> OrientationReport {
    let normals = skin_normals(source_mesh, warped);
    let stride = (warped.len() / SAMPLES).max(1);
    let picks: Vec<usize> = (0..warped.len()).step_by(stride).collect();
    let queries: Vec<Point3> = picks.iter().map(|&i| warped[i]).collect();
    let hits = bvh.closest_points(target, &queries);
    let (facing, facing_away) = picks
        .par_iter()
        .zip(&hits)
        .filter(|(_, hit)| hit.distance <= max_distance)
        .map(|(&i, hit)| {
            let n_target = target.face_normal(hit.triangle as usize);
            let cos = normals[i].dot(&n_target.try_normalize(0.0).unwrap_or_default());
            (usize::from(cos >= DECISIVE_COS), usize::from(cos <= -DECISIVE_COS))
        })
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    OrientationReport { facing, facing_away, flipped: false, rewound: 0 }
}

/// The target with every triangle's winding reversed (the same vertices and seams).
#[must_use]
pub fn reversed(target: &TriMesh) -> TriMesh {
    target.with_triangles(target.triangles().iter().map(|&[a, b, c]| [a, c, b]).collect())
}

/// The warning for a target some of whose triangles were wound against their neighbours.
#[must_use]
pub fn rewound_warning(turned: usize, n_triangles: usize) -> String {
    format!(
        "{turned} of the target's {n_triangles} triangles were wound against their \
         neighbours: matched as turned over to agree; the output keeps the input's triangles"
    )
}

/// The warning for a flipped target.
#[must_use]
pub fn warning(vote: &OrientationReport) -> String {
    format!(
        "the target's triangles wind inward ({} of {} sampled skin points face away from it): \
         matched against the reversed winding; the output keeps the input's triangles",
        vote.facing_away,
        vote.facing + vote.facing_away
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::test_util::face_grid;

    /// A gently curved sheet facing +z and the same sheet 0.01 above it.
    fn cap_and_lifted() -> (TriMesh, Vec<Point3>) {
        let grid = face_grid(30, 30);
        let cap: Vec<Point3> = grid
            .positions()
            .iter()
            .map(|p| {
                let (x, y) = (p.x - 0.5, p.y - 0.5);
                Point3::new(p.x, p.y, -0.3 * x.mul_add(x, y * y))
            })
            .collect();
        let lifted = cap.iter().map(|p| Point3::new(p.x, p.y, p.z + 0.01)).collect();
        (grid.with_positions(cap).expect("finite"), lifted)
    }

    #[test]
    fn a_target_wound_inward_is_outvoted_and_one_wound_outward_is_not() {
        let (cap, lifted) = cap_and_lifted();
        let bvh = MeshBvh::build(&cap);
        let outward = vote(&cap, &lifted, &cap, &bvh, 0.1);
        assert!(outward.facing > 900 && outward.facing_away == 0, "{outward:?}");
        let inward = reversed(&cap);
        let bvh = MeshBvh::build(&inward);
        let flipped = vote(&cap, &lifted, &inward, &bvh, 0.1);
        assert!(flipped.facing_away > 900 && flipped.facing == 0, "{flipped:?}");
        // Reversing twice gives the mesh back.
        assert_eq!(reversed(&inward).triangles(), cap.triangles());
    }

    #[test]
    fn matches_beyond_the_distance_bound_do_not_vote() {
        let (cap, lifted) = cap_and_lifted();
        let bvh = MeshBvh::build(&cap);
        let none = vote(&cap, &lifted, &cap, &bvh, 0.001);
        assert_eq!((none.facing, none.facing_away), (0, 0));
    }
}
