//! Stage `target_denoise` (beyond the paper): a noisy scan's vertices pulled back towards
//! its surface before anything is matched to it.
//!
//! Scan noise moves each target vertex off its place on the face, along the surface as
//! well as across it. Every later stage works from those positions: the stick and relax
//! project the skin onto the rough surface, and the correspondence looks each target
//! vertex up where the noise put it, so its weights and shape deltas come from up to a
//! noise amplitude away (with the *true* skin, 0.3 mm of noise alone costs 0.37 mm of
//! correspondence). Taubin's λ|μ filter (Taubin 1995, §4; λ = ½, μ = −0.53) takes out
//! the high frequencies without shrinking the surface, and on a mesh of even
//! tessellation the umbrella mean is where a vertex belongs, so it also undoes part of
//! the noise along the surface. The filtered positions are what the transfer works on
//! (the report's Fig. 15 distances too: to the scan's surface without its noise); the
//! output keeps the target's own vertices (its bind pose is the mesh as given).
//!
//! How much: `k = round((n − 0.01) / 0.035)` iterations (at most [`MAX_ITERATIONS`]),
//! none at all when the target's [`surface_noise`] n is at most [`NOISE_GATE`]. The ICT
//! meshes measure 0.011–0.033 clean (sculpted, decimated, remeshed, subdivided), where
//! smoothing only moves vertices off their places (a clean target filtered once: corr
//! 1.149 → 1.162 mm on dev_units); Gaussian vertex noise of 0.15 / 0.3 / 0.5 / 1 mm on
//! the 11k face measures 0.044 / 0.085 / 0.131 / 0.216, whose best iteration counts for
//! the correspondence were 1 / 2 / 3–4 / 6, as for 0.6 mm on the 4.5k decimation (0.093:
//! 2). Border vertices (the neck cut, eye and mouth openings) are smoothed along their
//! border, by their neighbours on it, in the same steps: every surface neighbour of a
//! border vertex lies on one side, so the plain filter would pull the rim inwards along
//! the surface, and the rim is what the border hold in `relax` slides the skin's
//! openings along (eye joints 0.99 → 1.12 mm on unseen_noisy with the rims filtered as
//! the rest; 0.988 held in place, 0.928 smoothed along themselves). Seam copies share
//! their neighbours, so they move alike and stay one point.
//!
//! Measured on the noisy targets (corr / shape, off → on, with the shape smoothing
//! following the scan's noise): see the stage table of docs/accuracy-notes.md. Every clean target is
//! unchanged.

use rayon::prelude::*;

use crate::geometry::math::{Point3, Vector3};
use crate::geometry::mesh::{Adjacency, MeshError, TriMesh};
use crate::geometry::noise::surface_noise;
use crate::geometry::smooth::taubin_smooth_vector_field;
use crate::transfer::report::{DenoiseReport, Summary};
use crate::transfer::{Options, Report};

/// Noise level ([`surface_noise`]) at or below which a target is left as it is: above
/// every clean ICT mesh (0.033 at most), below 0.15 mm of noise on the 11k face (0.044).
pub const NOISE_GATE: f32 = 0.04;

/// Noise level the iteration count starts from, and the noise per iteration.
const NOISE_OFFSET: f32 = 0.01;
const NOISE_PER_ITERATION: f32 = 0.035;

/// Most λ|μ iterations applied, whatever the noise (n ≈ 0.29).
pub const MAX_ITERATIONS: usize = 8;

/// Taubin's shrinking and inflating steps.
const LAMBDA: f32 = 0.5;
const MU: f32 = -0.53;

/// λ|μ iterations for a target of noise level `noise`: 0 up to [`NOISE_GATE`].
#[must_use]
pub fn iterations_for(noise: f32) -> usize {
    // NaN (no measure) compares false and is no noise.
    if noise.is_nan() || noise <= NOISE_GATE {
        return 0;
    }
    let k = ((noise - NOISE_OFFSET) / NOISE_PER_ITERATION).round();
    (k as usize).clamp(1, MAX_ITERATIONS)
}

/// What the stage gives the transfer: the surface to match against and, when measured,
/// the target's noise as given (which the shape smoothing follows).
pub struct Denoised {
    pub target_mesh: TriMesh,
    pub noise: Option<f64>,
}

/// The target with its noise filtered (module docs), or as it is where the option is off
/// or no noise is measured. Fills the report's `denoise`.
///
/// # Errors
/// None in practice: the filtered positions are as many as the mesh's.
pub fn denoised(
    target_mesh: TriMesh,
    options: &Options,
    report: &mut Report,
) -> Result<Denoised, MeshError> {
    if !options.denoise_target {
        return Ok(Denoised { target_mesh, noise: None });
    }
    let noise = f64::from(surface_noise(&target_mesh));
    let iterations = iterations_for(noise as f32);
    report.denoise = DenoiseReport { noise, iterations, ..Default::default() };
    let as_given = |target_mesh| Ok(Denoised { target_mesh, noise: Some(noise) });
    if iterations == 0 {
        return as_given(target_mesh);
    }
    let (neighbours, along_border) = rims_along_themselves(&target_mesh);
    let mut field: Vec<Vector3> = target_mesh.positions().iter().map(|p| p.coords).collect();
    if taubin_smooth_vector_field(&neighbours, &mut field, iterations, LAMBDA, MU, None).is_err() {
        // A non-finite position (the mesh checks refuse those first): leave it as it is.
        return as_given(target_mesh);
    }
    let positions: Vec<Point3> = field.into_par_iter().map(Point3::from).collect();
    let moved: Vec<f64> = positions
        .par_iter()
        .zip(target_mesh.positions())
        .map(|(a, b)| f64::from((a - b).norm()))
        .collect();
    report.denoise.along_border = along_border;
    report.denoise.moved = Summary::of(&moved);
    let filtered = target_mesh.with_positions(positions)?;
    Ok(Denoised { target_mesh: filtered, noise: Some(noise) })
}

/// The target's vertex adjacency with every border vertex's row replaced by its
/// neighbours along the border (over the surface: copies of one point have one row), and
/// how many vertices that is.
fn rims_along_themselves(mesh: &TriMesh) -> (Adjacency, usize) {
    let surface = mesh.vertex_adjacency();
    let mut along: Vec<(u32, u32)> = Vec::new();
    for (tri, &edges) in mesh.triangles().iter().zip(&mesh.boundary_edges()) {
        for k in 0..3 {
            if edges & (1 << k) != 0 {
                let at = |c: usize| mesh.representative(tri[c] as usize) as u32;
                let (a, b) = (at(k), at((k + 1) % 3));
                along.extend([(a, b), (b, a)]);
            }
        }
    }
    along.sort_unstable();
    let mut on_border = 0;
    let adjacency = Adjacency::from_rows(mesh.n_vertices(), |v, row| {
        let r = mesh.representative(v) as u32;
        let from = along.partition_point(|&(a, _)| a < r);
        let to = along.partition_point(|&(a, _)| a <= r);
        if from == to {
            row.extend_from_slice(surface.neighbours(v));
        } else {
            on_border += 1;
            row.extend(along[from..to].iter().map(|&(_, b)| b));
        }
    });
    (adjacency, on_border)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::test_util::{Lcg, face_grid};

    /// A curved grid (a cylinder's quarter over x), with Gaussian-like noise of `sigma`
    /// edge lengths on every vertex.
    fn noisy_sheet(sigma: f32) -> (TriMesh, Vec<Point3>) {
        let flat = face_grid(40, 40);
        let bend = |p: &Point3| {
            let a = p.x * std::f32::consts::FRAC_PI_2;
            Point3::new(a.sin(), p.y, a.cos())
        };
        let clean: Vec<Point3> = flat.positions().iter().map(bend).collect();
        let h = flat.mean_edge_length();
        let mut rng = Lcg::new(11);
        let mut gauss = || (0..4).map(|_| rng.unit()).sum::<f32>() - 2.0;
        let noisy: Vec<Point3> = clean
            .iter()
            .map(|p| p + Vector3::new(gauss(), gauss(), gauss()) * (sigma * h))
            .collect();
        (flat.with_positions(noisy).expect("as many positions"), clean)
    }

    /// Mean distance between matching points of `a` and `b` where `inside`.
    fn mean_distance(a: &[Point3], b: &[Point3], inside: &[bool]) -> f32 {
        let (sum, n) = a
            .iter()
            .zip(b)
            .zip(inside)
            .filter(|&(_, &keep)| keep)
            .fold((0.0, 0), |(sum, n), ((p, q), _)| (sum + (p - q).norm(), n + 1));
        sum / n as f32
    }

    #[test]
    fn a_clean_surface_is_left_as_it_is() {
        let (mesh, _) = noisy_sheet(0.0);
        let mut report = Report::default();
        let out = denoised(mesh.clone(), &Options::default(), &mut report).expect("sized");
        assert_eq!(out.target_mesh.positions(), mesh.positions());
        assert_eq!(out.noise, Some(report.denoise.noise));
        assert_eq!(report.denoise.iterations, 0);
        assert!(report.denoise.noise <= f64::from(NOISE_GATE), "{}", report.denoise.noise);
    }

    #[test]
    fn noise_is_pulled_back_towards_the_surface_and_the_rim_along_itself() {
        let (mesh, clean) = noisy_sheet(0.15);
        let mut report = Report::default();
        let out = denoised(mesh.clone(), &Options::default(), &mut report).expect("sized");
        assert_eq!(out.noise, Some(report.denoise.noise));
        let out = out.target_mesh;
        assert!(report.denoise.iterations >= 1, "{:?}", report.denoise);
        let border = mesh.boundary_vertices();
        let interior: Vec<bool> = border.iter().map(|&b| !b).collect();
        let before = mean_distance(mesh.positions(), &clean, &interior);
        let after = mean_distance(out.positions(), &clean, &interior);
        assert!(after < 0.8 * before, "mean distance to the clean sheet {before} → {after}");
        assert_eq!(report.denoise.along_border, border.iter().filter(|&&b| b).count());
        let before = mean_distance(mesh.positions(), &clean, &border);
        let after = mean_distance(out.positions(), &clean, &border);
        assert!(after < 0.9 * before, "the rim's distance to the clean one {before} → {after}");
        // The rim is not pulled inwards: the edge at y = 0 keeps its mean y (noise has
        // mean 0), where averaging over surface neighbours would raise it towards h/2.
        let h = mesh.mean_edge_length();
        let edge: Vec<bool> = clean.iter().map(|p| p.y == 0.0).collect();
        let mean_y = |at: &[Point3]| {
            let ys: Vec<f32> =
                at.iter().zip(&edge).filter(|&(_, &e)| e).map(|(p, _)| p.y).collect();
            ys.iter().sum::<f32>() / ys.len() as f32
        };
        let shift = mean_y(out.positions()) - mean_y(mesh.positions());
        assert!(shift.abs() < 0.05 * h, "the rim moved {shift} inwards (edge {h})");
        // Off: nothing is filtered.
        let off = Options { denoise_target: false, ..Options::default() };
        let off = denoised(mesh.clone(), &off, &mut Report::default()).expect("sized");
        assert_eq!((off.target_mesh.positions(), off.noise), (mesh.positions(), None));
    }

    #[test]
    fn more_noise_gets_more_iterations_up_to_the_cap() {
        assert_eq!(iterations_for(0.033), 0);
        assert_eq!(iterations_for(f32::NAN), 0);
        assert_eq!(iterations_for(0.044), 1);
        assert_eq!(iterations_for(0.085), 2);
        assert_eq!(iterations_for(0.216), 6);
        assert_eq!(iterations_for(5.0), MAX_ITERATIONS);
    }
}
