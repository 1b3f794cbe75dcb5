//! How noisy a surface is: the part of its roughness that curvature does not explain.
//!
//! For every vertex `i` with neighbours `N(i)` and unit normal `n_i`, the normal part of
//! the umbrella vector,
//!
//! ```text
//! r_i = n_i · (x_i − mean_{j ∈ N(i)} x_j)
//! ```
//!
//! is about `κ_i h²` on a smooth surface (`κ` the mean curvature, `h` the edge length): it
//! varies smoothly over the surface, however curved. Noise on the vertex positions adds a
//! term that does not. So the residual of `r` after its own neighbourhood mean,
//!
//! ```text
//! ρ_i = r_i − mean_{j ∈ N(i)} r_j
//! ```
//!
//! is small wherever the surface is smooth (it is the curvature's second difference) and
//! about the noise's size where there is noise. [`surface_noise`] is
//! `median |ρ_i| / median edge length`: scale-free (metres or centimetres, dense or coarse
//! meshes alike), robust to a border or a few bad triangles.
//!
//! Measured on the ICT meshes: 0.008 on the source rig, 0.011–0.033 on eleven clean
//! targets (sculpted, decimated, remeshed, a 45k-vertex subdivision, caricatures), 0.033 /
//! 0.059 / 0.085 / 0.132 with Gaussian vertex noise of σ = 0.1 / 0.2 / 0.3 / 0.5 mm on the
//! 11k-vertex face (median edge about 2.3 mm), 0.051 with σ = 0.3 mm on its 4.5k-vertex
//! decimation.

use rayon::prelude::*;

use crate::geometry::math::median;
use crate::geometry::mesh::TriMesh;

/// The surface's noise level (module docs): `median |ρ_i| / median edge length`, 0 for a
/// mesh without edges. Copies of a vertex along a seam count once.
///
/// ```
/// use rigtransfer::geometry::noise::surface_noise;
/// use rigtransfer::geometry::test_util::icosphere;
/// // A sphere is curved everywhere but not noisy.
/// assert!(surface_noise(&icosphere(4)) < 0.01);
/// ```
#[must_use]
pub fn surface_noise(mesh: &TriMesh) -> f32 {
    let adjacency = mesh.vertex_adjacency();
    let normals = mesh.vertex_normals();
    let positions = mesh.positions();
    let counted = |v: usize| mesh.representative(v) == v && adjacency.degree(v) > 0;
    let normal_umbrella: Vec<f32> = (0..positions.len())
        .into_par_iter()
        .map(|v| {
            if !counted(v) {
                return 0.0;
            }
            let neighbours = adjacency.neighbours(v);
            let sum = neighbours
                .iter()
                .fold(nalgebra::Vector3::zeros(), |s, &u| s + positions[u as usize].coords);
            let mean = sum / neighbours.len() as f32;
            normals[v].dot(&(positions[v].coords - mean))
        })
        .collect();
    let mut residuals: Vec<f32> = (0..positions.len())
        .into_par_iter()
        .filter(|&v| counted(v))
        .map(|v| {
            let neighbours = adjacency.neighbours(v);
            let mean = neighbours.iter().map(|&u| normal_umbrella[u as usize]).sum::<f32>()
                / neighbours.len() as f32;
            (normal_umbrella[v] - mean).abs()
        })
        .collect();
    let mut edge_lengths: Vec<f32> = (0..positions.len())
        .into_par_iter()
        .filter(|&v| counted(v))
        .flat_map_iter(|v| {
            adjacency
                .neighbours(v)
                .iter()
                .filter(move |&&u| (u as usize) > v)
                .map(move |&u| (positions[u as usize] - positions[v]).norm())
        })
        .collect();
    let h = median(&mut edge_lengths);
    if h > 0.0 { median(&mut residuals) / h } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::math::Point3;
    use crate::geometry::test_util::{face_grid, icosphere, jittered};

    #[test]
    fn curvature_is_not_noise() {
        let sphere = icosphere(4);
        // The same sphere stretched threefold: curvature varies across it, smoothly.
        let egg = sphere
            .with_positions(
                sphere.positions().iter().map(|p| Point3::new(p.x, p.y, 3.0 * p.z)).collect(),
            )
            .expect("finite");
        assert!(surface_noise(&sphere) < 0.005, "{}", surface_noise(&sphere));
        assert!(surface_noise(&egg) < 0.01, "{}", surface_noise(&egg));
        assert_eq!(surface_noise(&face_grid(6, 6)), 0.0);
    }

    #[test]
    fn the_estimate_grows_with_the_noise_and_not_with_the_size() {
        let sphere = icosphere(4);
        let h = sphere.mean_edge_length();
        let clean = surface_noise(&sphere);
        let light = surface_noise(&jittered(&sphere, 0.05 * h, 7));
        let heavy = surface_noise(&jittered(&sphere, 0.2 * h, 7));
        assert!(light > 20.0 * clean.max(1e-4), "clean {clean}, light {light}");
        assert!((3.0..5.0).contains(&(heavy / light)), "light {light}, heavy {heavy}");
        // Scale-free: the same noisy sphere in other units reads the same.
        let noisy = jittered(&sphere, 0.2 * h, 7);
        let in_cm = noisy
            .with_positions(noisy.positions().iter().map(|p| p * 100.0).collect())
            .expect("finite");
        assert!((surface_noise(&in_cm) / heavy - 1.0).abs() < 1e-3);
    }
}
