//! Mesh generators and a seeded random source for tests (unit, integration and doc tests).
//!
//! Not part of the supported API: hidden from the docs, but `pub` (not `cfg(test)`) so
//! that integration tests and doctests can build fixtures in code instead of committing
//! files. Everything here is deterministic.

use crate::geometry::math::{Point3, Vector3};
use crate::geometry::mesh::TriMesh;

/// A tiny 64-bit linear congruential generator (Knuth's MMIX constants), so tests are
/// reproducible without a `rand` dependency. Not for anything but tests.
#[derive(Debug, Clone)]
pub struct Lcg(u64);

impl Lcg {
    /// A generator with the given seed.
    #[must_use]
    pub fn new(seed: u64) -> Self {
        let mut rng = Self(seed ^ 0x9E37_79B9_7F4A_7C15);
        rng.next_u64();
        rng
    }

    /// The next 64 random bits (the high bits of the LCG state are the good ones).
    pub fn next_u64(&mut self) -> u64 {
        self.0 =
            self.0.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        let x = self.0;
        x ^ (x >> 29)
    }

    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Uniform in `[0, 1)` in double precision.
    pub fn unit_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        (hi - lo).mul_add(self.unit(), lo)
    }

    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() >> 32) as usize * n) >> 32
    }

    /// Uniform in the cube `[-half, half]³`.
    pub fn point_in_cube(&mut self, half: f32) -> Point3 {
        Point3::new(self.range(-half, half), self.range(-half, half), self.range(-half, half))
    }
}

/// A unit icosphere: the icosahedron with each triangle split into four `subdivisions`
/// times, vertices pushed onto the unit sphere. It has `20 · 4^s` outward-facing
/// counter-clockwise triangles and `10 · 4^s + 2` vertices (shared, no duplicates).
///
/// # Panics
/// Never for `subdivisions ≤ 10` (about 21 M triangles).
#[must_use]
pub fn icosphere(subdivisions: u32) -> TriMesh {
    let t = (1.0 + 5f32.sqrt()) / 2.0;
    let mut positions: Vec<Point3> = [
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ]
    .iter()
    .map(|&[x, y, z]| Point3::from(Vector3::new(x, y, z).normalize()))
    .collect();
    let mut triangles: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..subdivisions {
        let mut midpoints = std::collections::HashMap::new();
        let mut next = Vec::with_capacity(triangles.len() * 4);
        let mut midpoint = |i: u32, j: u32, positions: &mut Vec<Point3>| -> u32 {
            let key = (i.min(j), i.max(j));
            *midpoints.entry(key).or_insert_with(|| {
                let m = positions[i as usize].coords + positions[j as usize].coords;
                positions.push(Point3::from(m.normalize()));
                (positions.len() - 1) as u32
            })
        };
        for &[a, b, c] in &triangles {
            let ab = midpoint(a, b, &mut positions);
            let bc = midpoint(b, c, &mut positions);
            let ca = midpoint(c, a, &mut positions);
            next.extend_from_slice(&[[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        triangles = next;
    }
    TriMesh::new(positions, triangles).expect("the icosphere is a valid mesh")
}

/// A flat grid over `[0, 1]²` in the plane `z = 0`, facing `+z`: `(nx + 1)(ny + 1)`
/// vertices in row-major order (`x` fastest) and `2 · nx · ny` triangles.
///
/// # Panics
/// If `nx` or `ny` is 0.
#[must_use]
pub fn face_grid(nx: usize, ny: usize) -> TriMesh {
    assert!(nx > 0 && ny > 0, "face_grid needs at least one cell");
    let mut positions = Vec::with_capacity((nx + 1) * (ny + 1));
    for j in 0..=ny {
        for i in 0..=nx {
            positions.push(Point3::new(i as f32 / nx as f32, j as f32 / ny as f32, 0.0));
        }
    }
    let idx = |i: usize, j: usize| (j * (nx + 1) + i) as u32;
    let mut triangles = Vec::with_capacity(2 * nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            triangles.push([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)]);
            triangles.push([idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]);
        }
    }
    TriMesh::new(positions, triangles).expect("the grid is a valid mesh")
}

/// Two [`face_grid`]s of `cells × cells`, `gap` apart with no edge between them, facing
/// each other like closed lips: the lower (`z = 0`, the first `(cells + 1)²` vertices
/// and `2 · cells²` triangles) faces `+z`, the upper (`z = gap`) faces `−z`.
#[must_use]
pub fn facing_sheets(cells: usize, gap: f32) -> TriMesh {
    let lower = face_grid(cells, cells);
    let n = lower.n_vertices() as u32;
    let mut positions = lower.positions().to_vec();
    positions.extend(lower.positions().iter().map(|p| Point3::new(p.x, p.y, gap)));
    let mut triangles = lower.triangles().to_vec();
    triangles.extend(lower.triangles().iter().map(|t| [t[0] + n, t[2] + n, t[1] + n]));
    TriMesh::new(positions, triangles).expect("two sheets")
}

/// A random triangle soup inside `[-1.2, 1.2]³`: `max(n_triangles, 1)` small triangles
/// with independent corners (no shared vertices), of which about three in twenty are
/// degenerate (collinear, two coincident corners, or all three coincident).
#[must_use]
pub fn random_soup(n_triangles: usize, seed: u64) -> TriMesh {
    let mut rng = Lcg::new(seed);
    let n_triangles = n_triangles.max(1);
    let mut positions = Vec::with_capacity(3 * n_triangles);
    let mut triangles = Vec::with_capacity(n_triangles);
    for t in 0..n_triangles {
        let centre = rng.point_in_cube(1.0);
        let a = centre + rng.point_in_cube(0.2).coords;
        let b = centre + rng.point_in_cube(0.2).coords;
        let c = centre + rng.point_in_cube(0.2).coords;
        let corners = match rng.below(20) {
            0 => [a, b, a + (b - a) * rng.range(-0.5, 1.5)],
            1 => [a, b, a],
            2 => [a, a, a],
            _ => [a, b, c],
        };
        positions.extend_from_slice(&corners);
        let base = (3 * t) as u32;
        triangles.push([base, base + 1, base + 2]);
    }
    TriMesh::new(positions, triangles).expect("the soup is a valid mesh")
}

/// `mesh` with every vertex moved by up to `amplitude` along each axis (uniform noise,
/// reproducible by `seed`).
///
/// # Panics
/// Never for finite inputs (the jittered mesh keeps the original's topology).
#[must_use]
pub fn jittered(mesh: &TriMesh, amplitude: f32, seed: u64) -> TriMesh {
    let mut rng = Lcg::new(seed);
    let mut jitter = || rng.range(-amplitude, amplitude);
    let positions: Vec<Point3> = mesh
        .positions()
        .iter()
        .map(|p| Point3::new(p.x + jitter(), p.y + jitter(), p.z + jitter()))
        .collect();
    mesh.with_positions(positions).expect("jittered positions are finite")
}
