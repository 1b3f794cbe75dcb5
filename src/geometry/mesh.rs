//! [`TriMesh`]: validated vertex positions and triangles, plus the per-mesh derived data
//! (normals, bounds, vertex adjacency) the transfer stages need.
//!
//! Conventions: positions are `f32` in scene units; triangles are counter-clockwise when
//! seen from their front side, so [`TriMesh::face_normal`] (`(b − a) × (c − a)`) points
//! out of the front face and has length twice the triangle's area.
//!
//! Invariants (checked once by [`TriMesh::new`] and [`TriMesh::with_positions`], relied on
//! by every query):
//! - there is at least one vertex and one triangle;
//! - every triangle index is `< n_vertices`;
//! - every coordinate is finite and `|x| ≤` [`MAX_COORDINATE_ABS`];
//! - `6 · n_triangles` fits in a `u32`, so [`Adjacency`] offsets cannot overflow.
//!
//! Zero-area (degenerate) triangles, including ones that repeat a vertex index, are
//! accepted because real scans contain them; every query handles them, and
//! [`TriMesh::n_degenerate_triangles`] counts them so a caller can report them.
//!
//! Seams: an exporter splits a vertex wherever its UV or normal changes, so a textured
//! asset's surface is cut along its UV seams into pieces whose borders coincide. The
//! topology here is that of the surface, not of the index list: vertices at bit-for-bit
//! the same position whose triangles share an edge across which the surface goes on are
//! copies of one surface point ([`TriMesh::representative`], the lowest index), which
//! also welds a triangle soup (a flat-shaded export); touching sheets that fold back
//! onto each other there (closed lips with coincident vertices) are not. Edges are
//! matched, borders found, neighbours listed and vertex normals summed over copies, so a
//! seam is no border, a field smoothed over the
//! [`Adjacency`] stays equal on copies that start equal (a shape's delta does not open
//! the seam), and a copy's normal is the surface's. Meshes without coincident vertices
//! (every ICT file) are unaffected.
//!
//! Topology caches: the vertex adjacency and the edge groups (borders, creases, winding)
//! depend on the triangles and the seams only. Each is built on first use and shared by
//! every mesh [`TriMesh::with_positions`] derives (the warped, stuck and relaxed skins), so
//! a transfer builds each once per surface; [`TriMesh::with_triangles`] starts afresh.

use std::sync::{Arc, OnceLock};

use rayon::prelude::*;

use crate::geometry::closest::{SurfacePoint, is_degenerate_triangle};
use crate::geometry::math::{MAX_COORDINATE_ABS, Point3, Vector3, bounding_diagonal};

/// Why a mesh was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeshError {
    #[error("mesh has no vertices")]
    NoVertices,
    #[error("mesh has no triangles")]
    NoTriangles,
    #[error(
        "triangle {triangle_idx} uses vertex {vertex_idx}, but there are {n_vertices} vertices"
    )]
    IndexOutOfRange { triangle_idx: usize, vertex_idx: u32, n_vertices: usize },
    #[error("vertex {vertex_idx} has a non-finite coordinate")]
    NonFinite { vertex_idx: usize },
    #[error("vertex {vertex_idx} has a coordinate beyond ±{limit}")]
    CoordinateTooLarge { vertex_idx: usize, limit: f32 },
    #[error("mesh has {n_triangles} triangles, more than the supported {max}")]
    TooLarge { n_triangles: usize, max: usize },
    #[error("expected {expected} positions (one per vertex), got {found}")]
    CountMismatch { expected: usize, found: usize },
}

/// Most triangles a mesh may have: the CSR adjacency stores up to six entries per triangle
/// in `u32` offsets.
const MAX_TRIANGLES: usize = (u32::MAX / 6) as usize;

/// A triangle's neighbour across one of its edges in [`TriMesh::consistently_wound`]:
/// the neighbour's index, with the top bit set when both run along the edge the same
/// way (indices stay below `MAX_TRIANGLES`, far under 2³¹); `NONE` for no neighbour.
#[derive(Clone, Copy)]
struct Link(u32);

impl Link {
    const NONE: Self = Self(u32::MAX);
    const SAME_WAY: u32 = 1 << 31;

    /// Puts `(triangle, same_way)` in the first free place of `row` (a triangle has at
    /// most one neighbour per edge, so there always is one).
    fn add(row: &mut [Self; 3], triangle: u32, same_way: bool) {
        if let Some(free) = row.iter_mut().find(|l| l.0 == u32::MAX) {
            *free = Self(triangle | if same_way { Self::SAME_WAY } else { 0 });
        }
    }

    fn get(self) -> Option<(u32, bool)> {
        (self.0 != u32::MAX).then_some((self.0 & !Self::SAME_WAY, self.0 & Self::SAME_WAY != 0))
    }
}

/// A triangle mesh whose indices and coordinates have been validated.
///
/// # Invariants
/// See the module documentation: non-empty, indices in range, coordinates finite and
/// bounded.
#[derive(Debug, Clone)]
pub struct TriMesh {
    positions: Vec<Point3>,
    triangles: Vec<[u32; 3]>,
    /// Each vertex's representative among the vertices at its position (module docs);
    /// `None` when no two vertices share a position.
    copies: Option<Vec<u32>>,
    /// [`TriMesh::vertex_adjacency`], built on first use. It depends on the triangles
    /// and the copies only, so meshes made by [`TriMesh::with_positions`] (the warped,
    /// stuck and relaxed skins) share one: a transfer builds each surface's adjacency
    /// once instead of once per stage that smooths over it.
    adjacency: Arc<OnceLock<Adjacency>>,
    /// [`TriMesh::edge_groups`], built on first use and shared like `adjacency` (the
    /// border, the crease and the winding tests all start from it).
    edges: Arc<OnceLock<EdgeGroups>>,
}

/// Equal positions, triangles and seams; whether the topology caches were filled yet is
/// no part of a mesh's value.
impl PartialEq for TriMesh {
    fn eq(&self, other: &Self) -> bool {
        self.positions == other.positions
            && self.triangles == other.triangles
            && self.copies == other.copies
    }
}

/// Vertex-to-vertex adjacency in compressed sparse row form.
///
/// The neighbours of vertex `v` are `neighbours[offsets[v]..offsets[v + 1]]`, sorted
/// ascending and without duplicates or `v` itself.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Adjacency {
    /// `n_vertices + 1` entries; `offsets[0] == 0` and the last equals `neighbours.len()`.
    offsets: Vec<u32>,
    /// The concatenated neighbour lists.
    neighbours: Vec<u32>,
}

impl Adjacency {
    /// The adjacency of `triangles` over `n` vertices (corners must be below `n`), for a
    /// triangle set that is no [`TriMesh`] (an influence object's primitives, say).
    #[must_use]
    pub fn of_triangles(n: usize, triangles: &[[u32; 3]]) -> Self {
        adjacency_of(n, triangles)
    }

    /// Every vertex given its representative's row (`copies[v]`, see [`TriMesh`]'s seams).
    fn shared_by_copies(&self, copies: &[u32]) -> Self {
        let mut offsets = Vec::with_capacity(copies.len() + 1);
        let mut neighbours = Vec::with_capacity(self.neighbours.len());
        offsets.push(0u32);
        for &r in copies {
            neighbours.extend_from_slice(self.neighbours(r as usize));
            // At most six entries per triangle corner, bounded by u32 (module invariants).
            offsets.push(u32::try_from(neighbours.len()).unwrap_or(u32::MAX));
        }
        Self { offsets, neighbours }
    }

    /// The adjacency of `n` vertices whose row `v` is what `row(v, buffer)` appends to the
    /// buffer (entries below `n`), sorted and made distinct: a smoothing over other
    /// neighbours than the triangles' (a border vertex's along its border, say).
    #[must_use]
    pub fn from_rows(n: usize, mut row: impl FnMut(usize, &mut Vec<u32>)) -> Self {
        let mut offsets = Vec::with_capacity(n + 1);
        let mut neighbours = Vec::new();
        offsets.push(0u32);
        for v in 0..n {
            let start = neighbours.len();
            row(v, &mut neighbours);
            neighbours[start..].sort_unstable();
            let mut kept = start;
            for k in start..neighbours.len() {
                if kept == start || neighbours[k] != neighbours[kept - 1] {
                    neighbours[kept] = neighbours[k];
                    kept += 1;
                }
            }
            neighbours.truncate(kept);
            offsets.push(u32::try_from(neighbours.len()).unwrap_or(u32::MAX));
        }
        Self { offsets, neighbours }
    }

    /// Number of vertices the adjacency covers.
    #[must_use]
    pub fn n_vertices(&self) -> usize {
        self.offsets.len() - 1
    }

    /// The sorted, distinct neighbours of vertex `v`.
    ///
    /// # Panics
    /// If `v >= self.n_vertices()` (a caller bug, not a data error).
    #[must_use]
    pub fn neighbours(&self, v: usize) -> &[u32] {
        &self.neighbours[self.offsets[v] as usize..self.offsets[v + 1] as usize]
    }

    /// Number of neighbours of vertex `v`.
    ///
    /// # Panics
    /// If `v >= self.n_vertices()`.
    #[must_use]
    pub fn degree(&self, v: usize) -> usize {
        (self.offsets[v + 1] - self.offsets[v]) as usize
    }

    /// The CSR offsets (`n_vertices + 1` entries).
    #[must_use]
    pub fn offsets(&self) -> &[u32] {
        &self.offsets
    }

    /// The concatenated neighbour lists.
    #[must_use]
    pub fn all_neighbours(&self) -> &[u32] {
        &self.neighbours
    }

    /// Number of undirected edges (each stored twice).
    #[must_use]
    pub fn n_edges(&self) -> usize {
        self.neighbours.len() / 2
    }

    /// Every vertex at most `limit` edges from one of `sources`, with that edge count
    /// (a breadth-first search from all sources at once), nearest first; sources count 0.
    /// Out-of-range sources are skipped.
    ///
    /// ```
    /// use rigtransfer::geometry::test_util::face_grid;
    /// let grid = face_grid(4, 4); // 5 × 5 vertices, row-major, diagonals included
    /// let near = grid.vertex_adjacency().hops_within(&[12], 1);
    /// assert_eq!(near[0], (12, 0));
    /// assert!(near[1..].iter().all(|&(_, hops)| hops == 1));
    /// ```
    #[must_use]
    pub fn hops_within(&self, sources: &[usize], limit: u32) -> Vec<(u32, u32)> {
        let n = self.n_vertices();
        let mut hops = vec![u32::MAX; n];
        let mut found: Vec<(u32, u32)> = Vec::new();
        for &s in sources.iter().filter(|&&s| s < n) {
            if hops[s] == u32::MAX {
                hops[s] = 0;
                found.push((s as u32, 0));
            }
        }
        // `found` is the queue: its entries are in order of hops.
        let mut next = 0;
        while let Some(&(v, h)) = found.get(next) {
            next += 1;
            if h == limit {
                continue;
            }
            for &j in self.neighbours(v as usize) {
                if hops[j as usize] == u32::MAX {
                    hops[j as usize] = h + 1;
                    found.push((j, h + 1));
                }
            }
        }
        found
    }
}

/// Checks one position against the coordinate invariants.
/// Rows of values per vertex in compressed sparse row form: `each(t, triangle)` yields
/// the `(vertex, value)` pairs of triangle `t`, and row `v` holds the values paired with
/// `v`, in triangle order. Returns the `n + 1` row offsets and the values. `each` is
/// called twice per triangle (count, then fill), so it must yield the same pairs both
/// times.
pub(crate) fn vertex_rows<I: IntoIterator<Item = (u32, u32)>>(
    n: usize,
    triangles: &[[u32; 3]],
    each: impl Fn(u32, [u32; 3]) -> I,
) -> (Vec<u32>, Vec<u32>) {
    let mut offsets = vec![0u32; n + 1];
    // The mesh constructor bounds the triangle count by u32.
    for (t, &tri) in triangles.iter().enumerate() {
        for (v, _) in each(t as u32, tri) {
            offsets[v as usize + 1] += 1;
        }
    }
    for i in 0..n {
        offsets[i + 1] += offsets[i];
    }
    let mut cursor = offsets.clone();
    let mut values = vec![0u32; offsets[n] as usize];
    for (t, &tri) in triangles.iter().enumerate() {
        for (v, value) in each(t as u32, tri) {
            values[cursor[v as usize] as usize] = value;
            cursor[v as usize] += 1;
        }
    }
    (offsets, values)
}

/// The unnormalised face normal `(b − a) × (c − a)` of `triangle` with its corners at
/// `positions` (another embedding of a mesh's topology, say): it points out of the
/// counter-clockwise front face and its length is twice the triangle's area.
#[must_use]
#[inline]
pub fn face_normal_at(positions: &[Point3], triangle: &[u32; 3]) -> Vector3 {
    let [a, b, c] = triangle.map(|v| positions[v as usize]);
    (b - a).cross(&(c - a))
}

/// Sums each triangle's unnormalised face normal into its corners, then normalises.
///
/// The face normals and the normalisation run in parallel; the sums run in triangle
/// order on one thread, so the result does not depend on the thread count.
fn area_weighted_normals(
    triangles: &[[u32; 3]],
    positions: &[Point3],
    copies: Option<&[u32]>,
) -> Vec<Vector3> {
    let faces: Vec<Vector3> = triangles
        .par_iter()
        .with_min_len(PARALLEL_MIN_LEN)
        .map(|tri| face_normal_at(positions, tri))
        .collect();
    let mut normals = vec![Vector3::zeros(); positions.len()];
    let at = |v: u32| copies.map_or(v, |c| c[v as usize]) as usize;
    for (tri, n) in triangles.iter().zip(&faces) {
        for &v in tri {
            normals[at(v)] += n;
        }
    }
    if let Some(copies) = copies {
        for (v, &r) in copies.iter().enumerate() {
            normals[v] = normals[r as usize];
        }
    }
    normals.par_iter_mut().with_min_len(PARALLEL_MIN_LEN).for_each(|n| {
        *n = n.try_normalize(f32::MIN_POSITIVE).unwrap_or_else(Vector3::zeros);
    });
    normals
}

/// Smallest piece of a per-vertex or per-triangle loop given to one rayon task.
const PARALLEL_MIN_LEN: usize = 4096;

/// The vertex adjacency of `triangles` over `n` vertices (each corner names its two
/// triangle neighbours; rows sorted and de-duplicated).
fn adjacency_of(n: usize, triangles: &[[u32; 3]]) -> Adjacency {
    let (counts, mut raw) = vertex_rows(n, triangles, |_, [a, b, c]| {
        [(a, b), (a, c), (b, c), (b, a), (c, a), (c, b)].into_iter().filter(|(v, u)| u != v)
    });
    // Sort and de-duplicate each row, compacting in place.
    let mut offsets = vec![0u32; n + 1];
    let mut write = 0usize;
    for v in 0..n {
        let (start, end) = (counts[v] as usize, counts[v + 1] as usize);
        raw[start..end].sort_unstable();
        let mut last = None;
        for i in start..end {
            let u = raw[i];
            if last != Some(u) {
                raw[write] = u;
                write += 1;
                last = Some(u);
            }
        }
        // `write` ≤ the number of raw entries, which the constructor bounds by u32.
        offsets[v + 1] = u32::try_from(write).unwrap_or(u32::MAX);
    }
    raw.truncate(write);
    raw.shrink_to_fit();
    Adjacency { offsets, neighbours: raw }
}

/// Each vertex's representative: the lowest index among the vertices at bit-for-bit its
/// position (−0 as +0) that the surface joins it to; `None` when no vertex has such a copy.
/// Two copies are joined where a triangle at one and a triangle at the other share an edge
/// (both ends at equal positions) that is open in the index list on both sides (as every
/// edge of a split is) and the surface goes on across it instead of folding back: their normals, with the winding made to agree along the edge, at most 154° apart
/// ([`FOLD_BACK_COS`]). That tells a seam, where the two sides continue one surface, from
/// two sheets that touch (closed lips modelled with coincident vertices), which fold back
/// onto each other at their common edge or each have their own faces on both sides of it
/// (a lip's outer skin and its lining): those stay apart, so each lip keeps its own
/// neighbours and normals. Judging by the faces at a shared edge, not by each copy's own
/// normal, is what welds a triangle soup (a flat-shaded export writes every triangle with
/// its own three vertices), where a copy's normal is one face's and the faces around a
/// point on a ridge differ by more than 90° though the surface goes on: dev_permuted as a
/// soup kept 51 of its 11,248 points split when copies were joined by their own normals
/// within 90°, none now. A copy with no normal of its own (used by no triangle, or by
/// degenerate ones only) joins the first vertex at its position.
fn representatives(positions: &[Point3], triangles: &[[u32; 3]]) -> Option<Vec<u32>> {
    let bits = |x: f32| if x == 0.0 { 0 } else { x.to_bits() };
    let key = |v: u32| {
        let p = positions[v as usize];
        [bits(p.x), bits(p.y), bits(p.z)]
    };
    // The constructor bounds the vertex count by what the triangles index (u32).
    let mut keyed: Vec<([u32; 3], u32)> =
        (0..positions.len()).into_par_iter().map(|i| (key(i as u32), i as u32)).collect();
    keyed.par_sort_unstable();
    let runs: Vec<&[([u32; 3], u32)]> =
        keyed.chunk_by(|a, b| a.0 == b.0).filter(|run| run.len() > 1).collect();
    if runs.is_empty() {
        return None;
    }
    let mut copied = vec![false; positions.len()];
    for &(_, v) in runs.iter().copied().flatten() {
        copied[v as usize] = true;
    }
    let mut parent: Vec<u32> = (0..positions.len()).map(|v| v as u32).collect();
    for (a, b) in copies_across_shared_edges(positions, triangles, &copied, key) {
        union(&mut parent, a, b);
    }
    let normals = area_weighted_normals(triangles, positions, None);
    let mut copies: Vec<u32> = (0..positions.len()).map(|v| v as u32).collect();
    let mut roots: Vec<u32> = Vec::new();
    for run in runs {
        // A component's root is its lowest vertex (`union` keeps the lower root), and the
        // run's first vertex, its lowest, is the root of its own component.
        let first = run[0].1;
        roots.clear();
        roots.extend(run.iter().map(|&(_, v)| find(&mut parent, v)));
        let mut sorted = roots.clone();
        sorted.sort_unstable();
        let members =
            |r: u32| sorted.partition_point(|&x| x <= r) - sorted.partition_point(|&x| x < r);
        for (&(_, v), &root) in run.iter().zip(&roots) {
            let alone = root == v && members(v) == 1;
            copies[v as usize] =
                if alone && normals[v as usize] == Vector3::zeros() { first } else { root };
        }
    }
    copies.iter().enumerate().any(|(v, &c)| c != v as u32).then_some(copies)
}

/// Cosine of the angle between two faces' normals at a shared edge beyond which they fold
/// back onto each other (touching sheets, about 180°) instead of going on (154°: the
/// sharpest edges of the ICT skins, at the nostrils and lid margins, turn by up to 143°).
const FOLD_BACK_COS: f32 = -0.9;

/// Faces on one geometric edge beyond which [`copies_across_shared_edges`] compares each
/// with the next only (a non-manifold remesh has three or four).
const MAX_FACES_PER_EDGE: usize = 8;

/// Pairs of vertices at equal positions whose triangles share an edge across which the
/// surface goes on (see [`representatives`]); only edges with a copied end are looked at.
fn copies_across_shared_edges(
    positions: &[Point3],
    triangles: &[[u32; 3]],
    copied: &[bool],
    key: impl Fn(u32) -> [u32; 3] + Sync,
) -> Vec<(u32, u32)> {
    // (lower end's key, higher end's key, triangle, lower end, higher end, whether the
    // triangle runs from the lower end to the higher).
    type Edge = ([u32; 3], [u32; 3], u32, u32, u32, bool);
    let mut edges: Vec<Edge> = triangles
        .par_iter()
        .enumerate()
        .flat_map_iter(|(t, tri)| {
            let key = &key;
            (0..3).filter_map(move |k| {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                if !(copied[a as usize] || copied[b as usize]) {
                    return None;
                }
                let (ka, kb) = (key(a), key(b));
                match ka.cmp(&kb) {
                    std::cmp::Ordering::Less => Some((ka, kb, t as u32, a, b, true)),
                    std::cmp::Ordering::Greater => Some((kb, ka, t as u32, b, a, false)),
                    std::cmp::Ordering::Equal => None,
                }
            })
        })
        .collect();
    // Only edges open in the index list join copies: a seam's and a soup's are (each side
    // of the split has its own), while where two modelled sheets meet along coincident
    // vertices each sheet's edge has its own two faces (a lip's outer skin and its
    // lining), so the sheets are not welded through it.
    let mut by_index: Vec<(u32, u32)> =
        edges.iter().map(|e| (e.3.min(e.4), e.3.max(e.4))).collect();
    by_index.par_sort_unstable();
    let open = |e: &Edge| {
        let pair = (e.3.min(e.4), e.3.max(e.4));
        by_index.partition_point(|&p| p <= pair) - by_index.partition_point(|&p| p < pair) == 1
    };
    edges.retain(|e| open(e));
    edges.par_sort_unstable();
    let mut pairs = Vec::new();
    for shared in edges.chunk_by(|x, y| x.0 == y.0 && x.1 == y.1).filter(|c| c.len() > 1) {
        // More faces on one edge than a surface has is malformed input: comparing each with
        // the next keeps the work linear.
        let reach = if shared.len() > MAX_FACES_PER_EDGE { 2 } else { shared.len() };
        for (i, e) in shared.iter().enumerate() {
            for f in shared.iter().skip(i + 1).take(reach - 1) {
                if e.2 == f.2 {
                    continue;
                }
                let (n, m) = (
                    face_normal_at(positions, &triangles[e.2 as usize]),
                    face_normal_at(positions, &triangles[f.2 as usize]),
                );
                // Consistently wound neighbours run along their common edge in opposite
                // directions; a face wound against its neighbour is turned for the test.
                let m = if e.5 == f.5 { -m } else { m };
                if n.dot(&m) >= FOLD_BACK_COS * n.norm() * m.norm() {
                    pairs.push((e.3, f.3));
                    pairs.push((e.4, f.4));
                }
            }
        }
    }
    pairs
}

/// Union-find root of `v`, halving the path on the way.
fn find(parent: &mut [u32], mut v: u32) -> u32 {
    while parent[v as usize] != v {
        let up = parent[parent[v as usize] as usize];
        parent[v as usize] = up;
        v = up;
    }
    v
}

fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        parent[ra.max(rb) as usize] = ra.min(rb);
    }
}

fn check_position(vertex_idx: usize, p: &Point3) -> Result<(), MeshError> {
    if !p.coords.iter().all(|x| x.is_finite()) {
        return Err(MeshError::NonFinite { vertex_idx });
    }
    if p.coords.iter().any(|x| x.abs() > MAX_COORDINATE_ABS) {
        return Err(MeshError::CoordinateTooLarge { vertex_idx, limit: MAX_COORDINATE_ABS });
    }
    Ok(())
}

impl TriMesh {
    /// Validates positions and triangles into a mesh.
    ///
    /// # Errors
    /// - [`MeshError::NoVertices`] / [`MeshError::NoTriangles`] for an empty input;
    /// - [`MeshError::IndexOutOfRange`] naming the first triangle with a bad index;
    /// - [`MeshError::NonFinite`] / [`MeshError::CoordinateTooLarge`] naming the first bad
    ///   vertex;
    /// - [`MeshError::TooLarge`] beyond `u32::MAX / 6` triangles.
    ///
    /// ```
    /// use rigtransfer::geometry::math::Point3;
    /// use rigtransfer::geometry::mesh::{MeshError, TriMesh};
    /// let p = vec![Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0)];
    /// let mesh = TriMesh::new(p.clone(), vec![[0, 1, 2]]).expect("valid");
    /// assert_eq!(mesh.n_triangles(), 1);
    /// assert_eq!(
    ///     TriMesh::new(p, vec![[0, 1, 3]]),
    ///     Err(MeshError::IndexOutOfRange { triangle_idx: 0, vertex_idx: 3, n_vertices: 3 })
    /// );
    /// ```
    pub fn new(positions: Vec<Point3>, triangles: Vec<[u32; 3]>) -> Result<Self, MeshError> {
        if positions.is_empty() {
            return Err(MeshError::NoVertices);
        }
        if triangles.is_empty() {
            return Err(MeshError::NoTriangles);
        }
        if triangles.len() > MAX_TRIANGLES {
            return Err(MeshError::TooLarge { n_triangles: triangles.len(), max: MAX_TRIANGLES });
        }
        let n_vertices = positions.len();
        for (triangle_idx, tri) in triangles.iter().enumerate() {
            for &vertex_idx in tri {
                if vertex_idx as usize >= n_vertices {
                    return Err(MeshError::IndexOutOfRange {
                        triangle_idx,
                        vertex_idx,
                        n_vertices,
                    });
                }
            }
        }
        for (vertex_idx, p) in positions.iter().enumerate() {
            check_position(vertex_idx, p)?;
        }
        let copies = representatives(&positions, &triangles);
        Ok(Self { positions, triangles, copies, adjacency: Arc::default(), edges: Arc::default() })
    }

    /// The same topology with new positions (for example the warped or stuck skin).
    ///
    /// # Errors
    /// [`MeshError::CountMismatch`] if `positions.len() != self.n_vertices()`, and
    /// [`MeshError::NonFinite`] / [`MeshError::CoordinateTooLarge`] for a bad coordinate.
    ///
    /// ```
    /// use rigtransfer::geometry::math::Vector3;
    /// use rigtransfer::geometry::test_util::face_grid;
    /// let mesh = face_grid(2, 2);
    /// let lifted: Vec<_> = mesh.positions().iter().map(|p| p + Vector3::z()).collect();
    /// let moved = mesh.with_positions(lifted).expect("same count, finite");
    /// assert_eq!(moved.triangles(), mesh.triangles());
    /// assert!(mesh.with_positions(vec![]).is_err());
    /// ```
    pub fn with_positions(&self, positions: Vec<Point3>) -> Result<Self, MeshError> {
        self.check_replacement(&positions)?;
        // The seams are this surface's (its copies stay copies of one point wherever the
        // new positions put it); points that newly coincide, two vertices stuck onto one
        // target corner, say, are not welded.
        Ok(Self {
            positions,
            triangles: self.triangles.clone(),
            copies: self.copies.clone(),
            adjacency: Arc::clone(&self.adjacency),
            edges: Arc::clone(&self.edges),
        })
    }

    /// The vertex that stands for `v`'s surface point: the lowest-index vertex at
    /// bit-for-bit the same position that the surface joins `v` to across shared edges
    /// (`v` itself unless an exporter split it along a seam or wrote a triangle soup; two
    /// touching sheets, such as closed lips modelled with coincident vertices, fold back
    /// onto each other and stay apart).
    ///
    /// ```
    /// use rigtransfer::geometry::math::Point3;
    /// use rigtransfer::geometry::mesh::TriMesh;
    /// let p = |x: f32, y: f32| Point3::new(x, y, 0.0);
    /// // Two triangles sharing an edge whose ends are split (a UV seam).
    /// let mesh = TriMesh::new(
    ///     vec![p(0.0, 0.0), p(1.0, 0.0), p(0.0, 1.0), p(1.0, 0.0), p(0.0, 1.0), p(1.0, 1.0)],
    ///     vec![[0, 1, 2], [3, 5, 4]],
    /// )
    /// .unwrap();
    /// assert_eq!((mesh.representative(3), mesh.representative(4), mesh.representative(5)), (1, 2, 5));
    /// assert!(mesh.boundary_edges().iter().all(|&m| m.count_ones() == 2)); // the seam is no border
    /// ```
    #[must_use]
    pub fn representative(&self, v: usize) -> usize {
        self.copies.as_ref().map_or(v, |c| c[v] as usize)
    }

    /// [`Adjacency::hops_within`] over the surface: copies of one surface point (seams)
    /// are that point, so a source's copies are sources and every copy of a point reached
    /// is listed with its edge count; nearest first.
    #[must_use]
    pub fn hops_within(&self, sources: &[usize], limit: u32) -> Vec<(u32, u32)> {
        let adjacency = self.vertex_adjacency();
        let Some(copies) = &self.copies else {
            return adjacency.hops_within(sources, limit);
        };
        let n = copies.len();
        let points: Vec<usize> =
            sources.iter().filter(|&&s| s < n).map(|&s| copies[s] as usize).collect();
        // The adjacency lists representatives only, so the search reaches those; each
        // copy then takes its representative's count.
        let reached = adjacency.hops_within(&points, limit);
        let mut hops = vec![u32::MAX; n];
        for &(v, h) in &reached {
            hops[v as usize] = h;
        }
        let mut found = reached;
        found.extend((0..n).filter_map(|v| {
            let r = copies[v] as usize;
            (r != v && hops[r] != u32::MAX).then(|| (v as u32, hops[r]))
        }));
        found.sort_by_key(|&(_, h)| h);
        found
    }

    /// Whether some vertices are copies of others (the mesh was split along seams).
    #[must_use]
    pub fn has_seams(&self) -> bool {
        self.copies.is_some()
    }

    /// The triangles with every corner at its representative (module docs), when there
    /// are copies.
    pub(crate) fn welded_triangles(&self) -> Option<Vec<[u32; 3]>> {
        let copies = self.copies.as_ref()?;
        Some(self.triangles.par_iter().map(|t| t.map(|v| copies[v as usize])).collect())
    }

    /// Whether `positions` may stand in for this mesh's: one per vertex, each finite and
    /// within range.
    fn check_replacement(&self, positions: &[Point3]) -> Result<(), MeshError> {
        if positions.len() != self.positions.len() {
            return Err(MeshError::CountMismatch {
                expected: self.positions.len(),
                found: positions.len(),
            });
        }
        for (vertex_idx, p) in positions.iter().enumerate() {
            check_position(vertex_idx, p)?;
        }
        Ok(())
    }

    /// The vertex positions.
    #[must_use]
    pub fn positions(&self) -> &[Point3] {
        &self.positions
    }

    /// The triangles, as counter-clockwise vertex index triples.
    #[must_use]
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// Number of vertices (at least 1).
    #[must_use]
    pub fn n_vertices(&self) -> usize {
        self.positions.len()
    }

    /// Number of triangles (at least 1).
    #[must_use]
    pub fn n_triangles(&self) -> usize {
        self.triangles.len()
    }

    /// The three corners of triangle `t`.
    ///
    /// # Panics
    /// If `t >= self.n_triangles()` (a caller bug).
    #[inline]
    #[must_use]
    pub fn triangle_points(&self, t: usize) -> [Point3; 3] {
        let [a, b, c] = self.triangles[t];
        [self.positions[a as usize], self.positions[b as usize], self.positions[c as usize]]
    }

    /// The unnormalised face normal `(b − a) × (c − a)` of triangle `t`: it points out of
    /// the counter-clockwise front face and its length is twice the triangle's area.
    ///
    /// # Panics
    /// If `t >= self.n_triangles()`.
    #[must_use]
    pub fn face_normal(&self, t: usize) -> Vector3 {
        face_normal_at(&self.positions, &self.triangles[t])
    }

    /// Number of triangles the nearest-point query treats as degenerate (see
    /// [`DEGENERATE_TRIANGLE_REL`](crate::geometry::math::DEGENERATE_TRIANGLE_REL)).
    #[must_use]
    pub fn n_degenerate_triangles(&self) -> usize {
        (0..self.triangles.len())
            .filter(|&t| {
                let [a, b, c] = self.triangle_points(t);
                is_degenerate_triangle(&a, &b, &c)
            })
            .count()
    }

    /// Area-weighted vertex normals, normalised.
    ///
    /// Each vertex sums the unnormalised face normals of its triangles (so larger faces
    /// count more). A vertex with no non-degenerate triangle, or whose normals cancel,
    /// keeps the zero vector.
    ///
    /// ```
    /// use rigtransfer::geometry::math::Vector3;
    /// use rigtransfer::geometry::test_util::face_grid;
    /// let normals = face_grid(3, 3).vertex_normals();
    /// assert!(normals.iter().all(|n| (n - Vector3::z()).norm() < 1e-6));
    /// ```
    #[must_use]
    pub fn vertex_normals(&self) -> Vec<Vector3> {
        area_weighted_normals(&self.triangles, &self.positions, self.copies.as_deref())
    }

    /// [`TriMesh::vertex_normals`] of this topology at other `positions` (the warped or
    /// stuck skin), without building that mesh: the same checks as
    /// [`TriMesh::with_positions`], no copy of the triangles.
    ///
    /// # Errors
    /// As [`TriMesh::with_positions`].
    ///
    /// ```
    /// use rigtransfer::geometry::math::Vector3;
    /// use rigtransfer::geometry::test_util::face_grid;
    /// let mesh = face_grid(2, 2);
    /// let flipped: Vec<_> = mesh.positions().iter().map(|p| p.xzy().into()).collect();
    /// let normals = mesh.vertex_normals_at(&flipped).expect("same count, finite");
    /// assert!(normals.iter().all(|n| (n + Vector3::y()).norm() < 1e-6));
    /// assert!(mesh.vertex_normals_at(&flipped[1..]).is_err());
    /// ```
    pub fn vertex_normals_at(&self, positions: &[Point3]) -> Result<Vec<Vector3>, MeshError> {
        self.check_replacement(positions)?;
        Ok(area_weighted_normals(&self.triangles, positions, self.copies.as_deref()))
    }

    /// The axis-aligned bounding box `(min, max)` of all vertices.
    #[must_use]
    pub fn bounding_box(&self) -> (Point3, Point3) {
        let mut lo = self.positions[0];
        let mut hi = self.positions[0];
        for p in &self.positions[1..] {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        (lo, hi)
    }

    /// Length of the bounding box diagonal (0 for a single point).
    #[must_use]
    pub fn diagonal(&self) -> f32 {
        bounding_diagonal(&self.positions)
    }

    /// Vertex-to-vertex adjacency over the triangle edges (self-loops from degenerate
    /// triangles are dropped). Vertices used by no triangle have no neighbours. Built on
    /// the first call and kept (shared with the meshes [`TriMesh::with_positions`] makes).
    ///
    /// ```
    /// use rigtransfer::geometry::test_util::face_grid;
    /// // 3 × 3 vertices; the centre (4) touches all eight others but 2 and 6, because
    /// // every cell is split along its (i, j)–(i + 1, j + 1) diagonal.
    /// let grid = face_grid(2, 2);
    /// let adjacency = grid.vertex_adjacency();
    /// assert_eq!(adjacency.neighbours(4), &[0, 1, 3, 5, 7, 8]);
    /// assert_eq!(adjacency.neighbours(0), &[1, 3, 4]);
    /// ```
    #[must_use]
    pub fn vertex_adjacency(&self) -> &Adjacency {
        self.adjacency.get_or_init(|| match (&self.copies, self.welded_triangles()) {
            (Some(copies), Some(welded)) => {
                adjacency_of(self.positions.len(), &welded).shared_by_copies(copies)
            }
            _ => adjacency_of(self.positions.len(), &self.triangles),
        })
    }

    /// Mean length over the distinct (undirected) edges; 0 if every triangle is a single
    /// repeated vertex.
    #[must_use]
    pub fn mean_edge_length(&self) -> f32 {
        let adjacency = self.vertex_adjacency();
        let mut sum = 0.0f64;
        let mut count = 0usize;
        // Copies share their representative's row: each edge once, between representatives.
        for v in (0..adjacency.n_vertices()).filter(|&v| self.representative(v) == v) {
            for &u in adjacency.neighbours(v) {
                if (u as usize) > v {
                    sum += f64::from((self.positions[u as usize] - self.positions[v]).norm());
                    count += 1;
                }
            }
        }
        if count == 0 { 0.0 } else { (sum / count as f64) as f32 }
    }

    /// Which edges lie on the open border of the surface: bit `k` of entry `t` is set when
    /// the edge from corner `k` to corner `k + 1` of triangle `t` belongs to no other
    /// triangle. A closed surface has none; a scan cropped at the neck has a ring of them.
    ///
    /// ```
    /// use rigtransfer::geometry::test_util::face_grid;
    /// let grid = face_grid(1, 1); // one cell, two triangles sharing the diagonal
    /// let border: u32 = grid.boundary_edges().iter().map(|m| m.count_ones()).sum();
    /// assert_eq!(border, 4);
    /// ```
    #[must_use]
    pub fn boundary_edges(&self) -> Vec<u8> {
        let mut mask = vec![0u8; self.triangles.len()];
        for slots in self.edge_groups().iter() {
            if let [slot] = slots {
                mask[*slot as usize / 3] |= 1 << (slot % 3);
            }
        }
        mask
    }

    /// The border of the largest piece of the triangles marked `inside` (joined across
    /// edges with exactly two triangles, both inside): `(t, k)` for each edge from corner
    /// `k` to `k + 1` of a triangle `t` of that piece whose other side is not in it (an
    /// open edge, a triangle outside, or a non-manifold edge). On a closed shell whose
    /// outer sheet is marked, that is the sheet's rim. Empty when nothing is inside.
    ///
    /// ```
    /// use rigtransfer::geometry::test_util::face_grid;
    /// let grid = face_grid(3, 3); // 3 × 3 squares, 18 triangles
    /// // The first two rows of squares, and one lone triangle in the last row.
    /// let mut inside: Vec<bool> = (0..18).map(|t| t < 12).collect();
    /// inside[17] = true;
    /// let border = grid.piece_border(&inside);
    /// assert_eq!(border.len(), 10); // the 2 × 3 block's rim, not the lone triangle's
    /// assert!(border.iter().all(|&(t, _)| t < 12));
    /// ```
    #[must_use]
    pub fn piece_border(&self, inside: &[bool]) -> Vec<(u32, u8)> {
        let (piece, sizes) = self.pieces(inside);
        let Some(largest) = (0..sizes.len()).max_by_key(|&p| (sizes[p], std::cmp::Reverse(p)))
        else {
            return Vec::new();
        };
        let in_piece = |slot: u32| piece[(slot / 3) as usize] == largest as u32;
        let mut border = Vec::new();
        for slots in self.edge_groups().iter() {
            if let [a, b] = slots
                && in_piece(*a)
                && in_piece(*b)
            {
                continue;
            }
            border.extend(slots.iter().filter(|&&s| in_piece(s)).map(|&s| (s / 3, (s % 3) as u8)));
        }
        border
    }

    /// The chains of the edges `(t, k)` (from corner `k` to `k + 1` of triangle `t`):
    /// edges that share a vertex (or copies of one) are one chain. Each edge's chain, and
    /// each chain's length (summed edge lengths), chains numbered in the order of their
    /// first edge. A sheet's rim and the holes a rough remesh leaves in it are chains.
    ///
    /// ```
    /// use rigtransfer::geometry::test_util::face_grid;
    /// let grid = face_grid(3, 3); // 3 × 3 unit-ninth squares
    /// // The grid's rim (12 edges), and the diagonal of a middle square apart from it.
    /// let mut edges = grid.piece_border(&vec![true; 18]);
    /// edges.push((8, 2));
    /// let (chain, lengths) = grid.chains(&edges);
    /// assert_eq!(lengths.len(), 2);
    /// assert!((lengths[0] - 4.0).abs() < 1e-6 && (lengths[1] - 2f64.sqrt() / 3.0).abs() < 1e-6);
    /// assert_eq!(chain.iter().filter(|&&c| c == 0).count(), 12);
    /// ```
    #[must_use]
    pub fn chains(&self, edges: &[(u32, u8)]) -> (Vec<u32>, Vec<f64>) {
        let ends: Vec<(u32, u32)> = edges
            .iter()
            .map(|&(t, k)| {
                let tri = self.triangles[t as usize];
                let at = |c: usize| self.representative(tri[c] as usize) as u32;
                (at(k as usize), at((k as usize + 1) % 3))
            })
            .collect();
        // Union-find over the vertices' representatives, by edge.
        let mut parent: Vec<u32> = (0..self.positions.len() as u32).collect();
        for &(a, b) in &ends {
            union(&mut parent, a, b);
        }
        let mut label_of_root = vec![u32::MAX; self.positions.len()];
        let mut lengths = Vec::new();
        let chain = ends
            .iter()
            .map(|&(a, b)| {
                let r = find(&mut parent, a) as usize;
                if label_of_root[r] == u32::MAX {
                    label_of_root[r] = lengths.len() as u32;
                    lengths.push(0.0);
                }
                let c = label_of_root[r];
                let (pa, pb) = (self.positions[a as usize], self.positions[b as usize]);
                lengths[c as usize] += f64::from((pa - pb).norm());
                c
            })
            .collect();
        (chain, lengths)
    }

    /// The pieces of the triangles marked `inside`, joined across edges with exactly two
    /// triangles, both inside: each triangle's piece (`u32::MAX` outside), and each
    /// piece's triangle count. Pieces are numbered in the order of their lowest triangle.
    ///
    /// ```
    /// use rigtransfer::geometry::test_util::face_grid;
    /// let grid = face_grid(3, 3);
    /// let mut inside = vec![false; 18];
    /// inside[0] = true; // the first square's two triangles
    /// inside[1] = true;
    /// inside[17] = true; // a triangle of the last square
    /// let (piece, sizes) = grid.pieces(&inside);
    /// assert_eq!(sizes, vec![2, 1]);
    /// assert_eq!((piece[0], piece[1], piece[17], piece[5]), (0, 0, 1, u32::MAX));
    /// ```
    #[must_use]
    pub fn pieces(&self, inside: &[bool]) -> (Vec<u32>, Vec<usize>) {
        let n = self.triangles.len();
        let inside = |t: usize| inside.get(t).copied().unwrap_or(false);
        // Union-find over the triangles (no list of neighbours per triangle: a closed
        // film-resolution target has millions).
        let mut parent: Vec<u32> = (0..n as u32).collect();
        for slots in self.edge_groups().iter() {
            if let [a, b] = slots {
                let (t, u) = (a / 3, b / 3);
                if t != u && inside(t as usize) && inside(u as usize) {
                    union(&mut parent, t, u);
                }
            }
        }
        let mut piece = vec![u32::MAX; n];
        let mut label_of_root = vec![u32::MAX; n];
        let mut sizes = Vec::new();
        for t in (0..n).filter(|&t| inside(t)) {
            let r = find(&mut parent, t as u32) as usize;
            if label_of_root[r] == u32::MAX {
                label_of_root[r] = sizes.len() as u32;
                sizes.push(0);
            }
            piece[t] = label_of_root[r];
            sizes[piece[t] as usize] += 1;
        }
        (piece, sizes)
    }

    /// The sharp edges between two triangles: `(t, k, u)` for the edge from corner `k` to
    /// `k + 1` of triangle `t` when exactly one other triangle `u` shares it and their unit
    /// normals meet at more than the angle whose cosine is `max_cos` (a crease: the rim of
    /// a thin closed shell, the seam where a cap closes a cut). Degenerate triangles
    /// (no normal) make no creases.
    ///
    /// ```
    /// use rigtransfer::geometry::test_util::icosphere;
    /// let sphere = icosphere(2); // neighbouring faces meet at about 14°
    /// assert!(sphere.crease_edges(0.5).is_empty());
    /// assert_eq!(sphere.crease_edges(0.999).len(), 480);
    /// ```
    #[must_use]
    pub fn crease_edges(&self, max_cos: f32) -> Vec<(u32, u8, u32)> {
        let unit = |t: usize| self.face_normal(t).try_normalize(0.0);
        self.edge_groups()
            .iter()
            .filter_map(|slots| match slots {
                [a, b] => Some((*a, *b)),
                _ => None,
            })
            .filter_map(|(a, b)| {
                let (t, u) = ((a / 3) as usize, (b / 3) as usize);
                let cos = unit(t)?.dot(&unit(u)?);
                (cos < max_cos).then_some((t as u32, (a % 3) as u8, u as u32))
            })
            .collect()
    }

    /// The mesh with every triangle wound as its neighbours are, when some are not (a
    /// scan or a cleanup tool that left faces flipped), and how many were turned over.
    ///
    /// Two triangles sharing an edge agree when they run along it in opposite directions.
    /// Over each connected piece (joined by edges with exactly two triangles, seams
    /// included), the triangles are sorted into the two windings a consistent surface
    /// allows, and the smaller group is turned over: the piece keeps the winding most of
    /// its triangles had (whether that is outward is the orientation vote's question). A
    /// piece that allows no consistent winding (a Möbius strip) keeps the first winding
    /// reached. `None` when every piece is consistent already.
    ///
    /// ```
    /// use rigtransfer::geometry::test_util::face_grid;
    /// let grid = face_grid(3, 3);
    /// assert!(grid.consistently_wound().is_none());
    /// let mut triangles = grid.triangles().to_vec();
    /// triangles[4] = [triangles[4][0], triangles[4][2], triangles[4][1]];
    /// let flipped = grid.with_triangles(triangles);
    /// let (fixed, turned) = flipped.consistently_wound().expect("one face disagrees");
    /// assert_eq!((turned, fixed.triangles()), (1, grid.triangles()));
    /// ```
    #[must_use]
    pub fn consistently_wound(&self) -> Option<(Self, usize)> {
        let welded = self.welded_triangles();
        let corners = welded.as_deref().unwrap_or(&self.triangles);
        let n = self.triangles.len();
        // Per triangle, its neighbour across each manifold edge and whether the two run
        // along it the same way. Each of a triangle's three edges is in one group, so it
        // has at most three: fixed rows, not a vector per triangle (2.3M allocations at
        // film resolution made this the largest serial step of a transfer).
        let mut links: Vec<[Link; 3]> = vec![[Link::NONE; 3]; n];
        for slots in self.edge_groups().iter() {
            if let [a, b] = *slots {
                let (t, u) = ((a / 3) as usize, (b / 3) as usize);
                let start = |s: u32| corners[(s / 3) as usize][(s % 3) as usize];
                let same_way = start(a) == start(b);
                if t != u {
                    Link::add(&mut links[t], u as u32, same_way);
                    Link::add(&mut links[u], t as u32, same_way);
                }
            }
        }
        let mut turn = vec![None::<bool>; n];
        let mut piece: Vec<usize> = Vec::new();
        let mut stack: Vec<usize> = Vec::new();
        let mut turned = 0usize;
        for seed in 0..n {
            if turn[seed].is_some() {
                continue;
            }
            turn[seed] = Some(false);
            piece.clear();
            stack.push(seed);
            while let Some(t) = stack.pop() {
                piece.push(t);
                let here = turn[t] == Some(true);
                for (u, same_way) in links[t].iter().filter_map(|l| l.get()) {
                    let u = u as usize;
                    if turn[u].is_none() {
                        // Running the edge the same way, u must be turned unlike t.
                        turn[u] = Some(here ^ same_way);
                        stack.push(u);
                    }
                }
            }
            let against = piece.iter().filter(|&&t| turn[t] == Some(true)).count();
            // Keep the winding most of the piece has.
            let flip_marked = against * 2 <= piece.len();
            for &t in &piece {
                let marked = turn[t] == Some(true);
                turn[t] = Some(marked == flip_marked);
            }
            turned += if flip_marked { against } else { piece.len() - against };
        }
        if turned == 0 {
            return None;
        }
        let triangles = self
            .triangles
            .iter()
            .zip(&turn)
            .map(|(&[a, b, c], t)| if *t == Some(true) { [a, c, b] } else { [a, b, c] })
            .collect();
        Some((self.with_triangles(triangles), turned))
    }

    /// The same vertices (and seams) with other triangles over them, whose indices must be
    /// in range (a rewinding or a reordering of this mesh's own).
    ///
    /// # Panics
    /// If a triangle indexes past the vertices (a caller bug).
    #[must_use]
    pub fn with_triangles(&self, triangles: Vec<[u32; 3]>) -> Self {
        let n = self.positions.len();
        assert!(
            triangles.iter().flatten().all(|&v| (v as usize) < n)
                && triangles.len() <= MAX_TRIANGLES,
            "with_triangles: indices out of range"
        );
        Self {
            positions: self.positions.clone(),
            triangles,
            copies: self.copies.clone(),
            adjacency: Arc::default(),
            edges: Arc::default(),
        }
    }

    /// The triangle corners `3 t + k` (edge from corner `k` to `k + 1` of triangle `t`) of
    /// each undirected edge, one group per edge (built once per topology, see `edges`).
    fn edge_groups(&self) -> &EdgeGroups {
        self.edges.get_or_init(|| self.group_edges())
    }

    fn group_edges(&self) -> EdgeGroups {
        let key = |a: u32, b: u32| if a < b { (a, b) } else { (b, a) };
        let welded = self.welded_triangles();
        let triangles = welded.as_deref().unwrap_or(&self.triangles);
        let mut edges: Vec<((u32, u32), u32)> = Vec::with_capacity(self.triangles.len() * 3);
        for (t, tri) in triangles.iter().enumerate() {
            for k in 0..3 {
                // An edge between two copies of one point (a sliver an exporter left on a
                // seam) has no length: no border, no neighbour.
                if self.copies.is_some() && tri[k] == tri[(k + 1) % 3] {
                    continue;
                }
                let edge = key(tri[k], tri[(k + 1) % 3]);
                // The constructor bounds the triangle count by u32.
                edges.push((edge, (t as u32) * 3 + k as u32));
            }
        }
        edges.par_sort_unstable();
        let (keys, slots): (Vec<(u32, u32)>, Vec<u32>) = edges.into_iter().unzip();
        // At most three corners per triangle, and the triangle count is bounded by u32 / 6.
        let at = |i: usize| u32::try_from(i).unwrap_or(u32::MAX);
        let mut starts: Vec<u32> =
            (0..keys.len()).filter(|&i| i == 0 || keys[i] != keys[i - 1]).map(at).collect();
        starts.push(at(keys.len()));
        EdgeGroups { slots, starts }
    }

    /// Per vertex, whether it touches a border edge (see [`TriMesh::boundary_edges`]).
    #[must_use]
    pub fn boundary_vertices(&self) -> Vec<bool> {
        self.vertices_of_edges(&self.boundary_edges())
    }

    /// The vertices touching any edge of `mask` (per triangle, as [`TriMesh::boundary_edges`]).
    fn vertices_of_edges(&self, mask: &[u8]) -> Vec<bool> {
        let mut on_border = vec![false; self.positions.len()];
        for (tri, &mask) in self.triangles.iter().zip(mask) {
            for k in 0..3 {
                if mask & (1 << k) != 0 {
                    on_border[self.representative(tri[k] as usize)] = true;
                    on_border[self.representative(tri[(k + 1) % 3] as usize)] = true;
                }
            }
        }
        // Every copy of a border point is on the border.
        if let Some(copies) = &self.copies {
            for (v, &r) in copies.iter().enumerate() {
                on_border[v] = on_border[r as usize];
            }
        }
        on_border
    }
}

/// Triangle corners grouped by the undirected edge they start (see `TriMesh::edge_groups`).
#[derive(Debug)]
struct EdgeGroups {
    slots: Vec<u32>,
    /// Where each group starts in `slots`, and `slots.len()` last.
    starts: Vec<u32>,
}

impl EdgeGroups {
    fn iter(&self) -> impl Iterator<Item = &[u32]> {
        self.starts.windows(2).map(|w| &self.slots[w[0] as usize..w[1] as usize])
    }
}

/// One connected component of a [`Border`]: an opening's rim or a cut.
#[derive(Debug, Clone, PartialEq)]
pub struct BorderLoop {
    /// Its vertices, ascending (every seam copy).
    pub vertices: Vec<u32>,
    /// The summed length of its edges.
    pub length: f64,
}

impl BorderLoop {
    /// The index of the longest of `loops` (a face's outer cut), the first on ties; `None`
    /// for none. With [`Border::loops`]' order, ties go to the loop of the lowest vertex.
    #[must_use]
    pub fn longest(loops: &[Self]) -> Option<usize> {
        (0..loops.len()).rev().max_by(|&a, &b| loops[a].length.total_cmp(&loops[b].length))
    }
}

/// The open border of a surface, for asking whether a closest point landed on it.
///
/// A closest-point query whose answer lies on the border of a cropped surface usually means
/// the query has no counterpart on that surface: it was dragged to the nearest edge.
#[derive(Debug, Clone)]
pub struct Border {
    edges: Vec<u8>,
    vertices: Vec<bool>,
}

/// Barycentric weight below which a surface point counts as on the opposite edge.
const ON_EDGE_BARY: f32 = 1e-4;

impl Border {
    /// The border of `mesh`.
    #[must_use]
    pub fn of(mesh: &TriMesh) -> Self {
        let edges = mesh.boundary_edges();
        let vertices = mesh.vertices_of_edges(&edges);
        Self { edges, vertices }
    }

    /// The border edges as `(triangle, corner k)`: the edge from corner `k` to `k + 1`.
    #[must_use]
    pub fn edges(&self) -> Vec<(u32, u8)> {
        let mut out = Vec::new();
        for (t, &mask) in self.edges.iter().enumerate() {
            for k in 0..3u8 {
                if mask & (1 << k) != 0 {
                    // The constructor bounds the triangle count by u32.
                    out.push((t as u32, k));
                }
            }
        }
        out
    }

    /// The vertices (ascending) of the border component of greatest length: the outer cut
    /// of a face (the neck, or a mask's outline) rather than its eye and mouth openings.
    /// Empty for a closed surface; `mesh` must be the mesh the border was taken of.
    #[must_use]
    pub fn longest_loop(&self, mesh: &TriMesh) -> Vec<u32> {
        let mut loops = self.loops(mesh);
        BorderLoop::longest(&loops).map(|k| loops.swap_remove(k).vertices).unwrap_or_default()
    }

    /// The border's connected components (loops, for a manifold border), in the order of
    /// their lowest vertex. A loop that crosses a seam is one loop: its vertices are
    /// joined through their representatives, and every copy is listed. `mesh` must be
    /// the mesh the border was taken of.
    #[must_use]
    pub fn loops(&self, mesh: &TriMesh) -> Vec<BorderLoop> {
        let edges: Vec<(u32, u32)> = self
            .edges()
            .into_iter()
            .map(|(t, k)| {
                let tri = mesh.triangles()[t as usize];
                let at = |c: usize| mesh.representative(tri[c] as usize) as u32;
                (at(k as usize), at((k as usize + 1) % 3))
            })
            .collect();
        // Union-find over the border vertices' representatives, by edge; a root is its
        // component's lowest vertex.
        let mut parent: Vec<u32> = (0..mesh.n_vertices() as u32).collect();
        for &(a, b) in &edges {
            union(&mut parent, a, b);
        }
        let mut length = vec![0.0f64; mesh.n_vertices()];
        for &(a, b) in &edges {
            let d = (mesh.positions()[a as usize] - mesh.positions()[b as usize]).norm();
            length[find(&mut parent, a) as usize] += f64::from(d);
        }
        let mut roots: Vec<u32> = edges.iter().map(|&(a, _)| find(&mut parent, a)).collect();
        roots.sort_unstable();
        roots.dedup();
        let mut loops: Vec<BorderLoop> = roots
            .iter()
            .map(|&r| BorderLoop { vertices: Vec::new(), length: length[r as usize] })
            .collect();
        for v in 0..mesh.n_vertices() as u32 {
            if self.vertices[v as usize] {
                let r = find(&mut parent, mesh.representative(v as usize) as u32);
                if let Ok(k) = roots.binary_search(&r) {
                    loops[k].vertices.push(v);
                }
            }
        }
        loops
    }

    /// Whether vertex `v` touches the border.
    #[must_use]
    pub fn has_vertex(&self, v: usize) -> bool {
        self.vertices[v]
    }

    /// Whether the surface has any border at all.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        !self.vertices.iter().any(|&b| b)
    }

    /// Whether `hit` (on triangle `hit.triangle` of the same mesh) lies on a border edge or
    /// border vertex.
    #[must_use]
    pub fn contains(&self, triangles: &[[u32; 3]], hit: &SurfacePoint) -> bool {
        let t = hit.triangle as usize;
        let mask = self.edges[t];
        for (k, (&weight, &corner)) in hit.bary.iter().zip(&triangles[t]).enumerate() {
            if weight >= 1.0 - ON_EDGE_BARY && self.vertices[corner as usize] {
                return true;
            }
            // The edge opposite corner k runs from corner k + 1 to corner k + 2.
            if weight <= ON_EDGE_BARY && mask & (1 << ((k + 1) % 3)) != 0 {
                return true;
            }
        }
        false
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::geometry::test_util::{face_grid, icosphere};

    fn p(x: f32, y: f32, z: f32) -> Point3 {
        Point3::new(x, y, z)
    }

    fn right_triangle() -> TriMesh {
        TriMesh::new(vec![p(0.0, 0.0, 0.0), p(1.0, 0.0, 0.0), p(0.0, 1.0, 0.0)], vec![[0, 1, 2]])
            .expect("valid triangle")
    }

    #[test]
    fn rows_given_in_any_order_with_repeats_are_sorted_and_distinct() {
        let rows: [&[u32]; 4] = [&[2, 1, 2], &[], &[0, 3, 0, 1], &[3]];
        let adjacency = Adjacency::from_rows(4, |v, row| row.extend_from_slice(rows[v]));
        assert_eq!(adjacency.n_vertices(), 4);
        assert_eq!(adjacency.neighbours(0), &[1, 2]);
        assert!(adjacency.neighbours(1).is_empty());
        assert_eq!(adjacency.neighbours(2), &[0, 1, 3]);
        assert_eq!(adjacency.neighbours(3), &[3]);
        assert_eq!(adjacency.offsets(), &[0, 2, 2, 5, 6]);
        // A mesh's own rows give its adjacency back.
        let grid = face_grid(3, 2);
        let own = grid.vertex_adjacency();
        let copy = Adjacency::from_rows(grid.n_vertices(), |v, row| {
            row.extend(own.neighbours(v).iter().rev());
        });
        assert_eq!(copy.offsets(), own.offsets());
        assert_eq!(copy.all_neighbours(), own.all_neighbours());
    }

    #[test]
    fn hops_within_are_breadth_first_edge_counts_up_to_the_limit() {
        let grid = face_grid(8, 8);
        let adjacency = grid.vertex_adjacency();
        // Two sources, one given twice, and one out of range.
        let near = adjacency.hops_within(&[0, 80, 0, 1000], 3);
        let mut hops = vec![None; grid.n_vertices()];
        for &(v, h) in &near {
            assert!(hops[v as usize].replace(h).is_none(), "vertex {v} listed twice");
        }
        assert_eq!((hops[0], hops[80]), (Some(0), Some(0)));
        assert!(near.windows(2).all(|w| w[0].1 <= w[1].1), "nearest first");
        for v in 0..grid.n_vertices() {
            let best_neighbour =
                adjacency.neighbours(v).iter().filter_map(|&j| hops[j as usize]).min();
            match hops[v] {
                Some(0) => assert!(v == 0 || v == 80),
                Some(h) => assert_eq!(best_neighbour, Some(h - 1), "vertex {v}"),
                // Beyond the limit: every listed neighbour is at the limit.
                None => assert!(best_neighbour.is_none_or(|b| b == 3), "vertex {v}"),
            }
        }
        // Corner 0 reaches (3, 0) along the bottom row in three edges, not (4, 0).
        assert_eq!((hops[3], hops[4]), (Some(3), None));
        assert_eq!(adjacency.hops_within(&[5], 0), [(5, 0)]);
    }

    #[test]
    fn one_triangle_accessors() {
        let mesh = right_triangle();
        assert_eq!(mesh.n_vertices(), 3);
        assert_eq!(mesh.n_triangles(), 1);
        assert_eq!(mesh.face_normal(0), Vector3::new(0.0, 0.0, 1.0));
        for n in mesh.vertex_normals() {
            assert_eq!(n, Vector3::z());
        }
        assert_eq!(mesh.bounding_box(), (p(0.0, 0.0, 0.0), p(1.0, 1.0, 0.0)));
        assert!((mesh.diagonal() - 2f32.sqrt()).abs() < 1e-6);
        let adjacency = mesh.vertex_adjacency();
        assert_eq!(adjacency.neighbours(0), &[1, 2]);
        assert_eq!(adjacency.neighbours(1), &[0, 2]);
        assert_eq!(adjacency.n_edges(), 3);
        let expected = (1.0 + 1.0 + 2f32.sqrt()) / 3.0;
        assert!((mesh.mean_edge_length() - expected).abs() < 1e-6);
        assert_eq!(mesh.n_degenerate_triangles(), 0);
    }

    #[test]
    fn rejects_bad_input() {
        let three = vec![p(0.0, 0.0, 0.0), p(1.0, 0.0, 0.0), p(0.0, 1.0, 0.0)];
        assert_eq!(TriMesh::new(vec![], vec![[0, 1, 2]]), Err(MeshError::NoVertices));
        assert_eq!(TriMesh::new(three.clone(), vec![]), Err(MeshError::NoTriangles));
        assert_eq!(
            TriMesh::new(three.clone(), vec![[0, 1, 2], [2, 1, 7]]),
            Err(MeshError::IndexOutOfRange { triangle_idx: 1, vertex_idx: 7, n_vertices: 3 })
        );
        let mut nan = three.clone();
        nan[1].y = f32::NAN;
        assert_eq!(TriMesh::new(nan, vec![[0, 1, 2]]), Err(MeshError::NonFinite { vertex_idx: 1 }));
        let mut inf = three.clone();
        inf[2].z = f32::NEG_INFINITY;
        assert_eq!(TriMesh::new(inf, vec![[0, 1, 2]]), Err(MeshError::NonFinite { vertex_idx: 2 }));
        let mut huge = three;
        huge[0].x = 1e20;
        assert!(matches!(
            TriMesh::new(huge, vec![[0, 1, 2]]),
            Err(MeshError::CoordinateTooLarge { vertex_idx: 0, .. })
        ));
    }

    #[test]
    fn with_positions_checks_count_and_finiteness() {
        let mesh = right_triangle();
        assert_eq!(
            mesh.with_positions(vec![p(0.0, 0.0, 0.0)]),
            Err(MeshError::CountMismatch { expected: 3, found: 1 })
        );
        let bad = vec![p(0.0, 0.0, 0.0), p(f32::INFINITY, 0.0, 0.0), p(0.0, 1.0, 0.0)];
        assert_eq!(mesh.with_positions(bad), Err(MeshError::NonFinite { vertex_idx: 1 }));
        let scaled: Vec<Point3> = mesh.positions().iter().map(|q| q * 2.0).collect();
        let moved = mesh.with_positions(scaled).expect("finite");
        assert_eq!(moved.face_normal(0), Vector3::new(0.0, 0.0, 4.0));
    }

    #[test]
    fn moved_copies_share_the_topology_caches_and_new_triangles_do_not() {
        let grid = face_grid(3, 3);
        let lifted: Vec<Point3> = grid.positions().iter().map(|q| q + Vector3::z()).collect();
        let moved = grid.with_positions(lifted).expect("same count");
        // Built once, on the moved copy: the original finds it.
        let built = moved.vertex_adjacency();
        assert!(std::ptr::eq(built, grid.vertex_adjacency()));
        assert_eq!(moved.boundary_edges(), grid.boundary_edges());

        let mut triangles = grid.triangles().to_vec();
        triangles.truncate(2);
        let fewer = grid.with_triangles(triangles);
        assert!(!std::ptr::eq(fewer.vertex_adjacency(), grid.vertex_adjacency()));
        assert_ne!(fewer.vertex_adjacency(), grid.vertex_adjacency());
        assert_ne!(fewer.boundary_edges(), grid.boundary_edges());
        // Whether a cache was filled is no part of the value.
        assert_eq!(
            grid,
            TriMesh::new(grid.positions().to_vec(), grid.triangles().to_vec())
                .expect("the same valid mesh")
        );
    }

    #[test]
    fn degenerate_triangles_are_accepted_and_counted() {
        // A zero-area sliver (collinear), a repeated index and a proper triangle.
        let positions =
            vec![p(0.0, 0.0, 0.0), p(1.0, 0.0, 0.0), p(2.0, 0.0, 0.0), p(0.0, 1.0, 0.0)];
        let mesh =
            TriMesh::new(positions, vec![[0, 1, 2], [1, 1, 3], [0, 1, 3]]).expect("accepted");
        assert_eq!(mesh.n_degenerate_triangles(), 2);
        let normals = mesh.vertex_normals();
        // Vertex 2 only touches the collinear triangle: its normal stays zero.
        assert_eq!(normals[2], Vector3::zeros());
        assert!((normals[0].norm() - 1.0).abs() < 1e-6);
        let adjacency = mesh.vertex_adjacency();
        assert_eq!(adjacency.neighbours(1), &[0, 2, 3]);
        assert!(adjacency.neighbours(1).iter().all(|&u| u != 1));
    }

    #[test]
    fn duplicate_vertices_and_isolated_vertices() {
        // Two coincident vertices and one unused vertex.
        let positions =
            vec![p(0.0, 0.0, 0.0), p(0.0, 0.0, 0.0), p(0.0, 1.0, 0.0), p(5.0, 5.0, 5.0)];
        let mesh = TriMesh::new(positions, vec![[0, 1, 2]]).expect("accepted");
        assert_eq!(mesh.n_degenerate_triangles(), 1);
        assert_eq!(mesh.vertex_adjacency().neighbours(3), &[] as &[u32]);
        assert_eq!(mesh.vertex_normals()[3], Vector3::zeros());
    }

    /// `face_grid(6, 4)` and the same grid split down the column x = ½ as an exporter
    /// splits a UV seam: the triangles right of it use appended copies of its vertices.
    /// Answers (whole, split, original of each split vertex).
    pub(crate) fn grid_split_down_the_middle() -> (TriMesh, TriMesh, Vec<usize>) {
        let whole = face_grid(6, 4);
        let on_seam = |v: u32| (whole.positions()[v as usize].x - 0.5).abs() < 1e-6;
        let mut positions = whole.positions().to_vec();
        let mut original: Vec<usize> = (0..positions.len()).collect();
        let mut copy_of = std::collections::HashMap::new();
        let triangles = whole
            .triangles()
            .iter()
            .map(|t| {
                let right = t.iter().map(|&v| whole.positions()[v as usize].x).sum::<f32>() > 1.5;
                t.map(|v| {
                    if !(right && on_seam(v)) {
                        return v;
                    }
                    *copy_of.entry(v).or_insert_with(|| {
                        positions.push(whole.positions()[v as usize]);
                        original.push(v as usize);
                        (positions.len() - 1) as u32
                    })
                })
            })
            .collect();
        let split = TriMesh::new(positions, triangles).expect("valid");
        (whole, split, original)
    }

    #[test]
    fn a_seam_is_no_border_and_its_copies_are_one_surface_point() {
        let (whole, split, original) = grid_split_down_the_middle();
        assert_eq!(split.n_vertices(), whole.n_vertices() + 5);
        assert!(split.has_seams() && !whole.has_seams());
        for (v, &o) in original.iter().enumerate() {
            assert_eq!(split.representative(v), o);
        }
        let count = |m: &TriMesh| m.boundary_edges().iter().map(|b| b.count_ones()).sum::<u32>();
        assert_eq!(count(&split), count(&whole));
        let (bw, bs) = (whole.boundary_vertices(), split.boundary_vertices());
        assert!(original.iter().enumerate().all(|(v, &o)| bs[v] == bw[o]));
        // The outline crosses the seam at the top and the bottom: one loop, with both copies.
        let (lw, ls) =
            (Border::of(&whole).longest_loop(&whole), Border::of(&split).longest_loop(&split));
        assert_eq!(ls.len(), lw.len() + 2);
        let (nw, ns) = (whole.vertex_normals(), split.vertex_normals());
        assert!(original.iter().enumerate().all(|(v, &o)| ns[v] == nw[o]));
        let (aw, adj) = (whole.vertex_adjacency(), split.vertex_adjacency());
        for (v, &o) in original.iter().enumerate() {
            assert_eq!(adj.neighbours(v), aw.neighbours(o), "vertex {v}");
        }
        assert_eq!(split.mean_edge_length(), whole.mean_edge_length());
        assert!(split.crease_edges(0.5).is_empty());
    }

    #[test]
    fn hops_over_a_seam_count_its_copies_as_one_point() {
        let (whole, split, original) = grid_split_down_the_middle();
        // From a vertex left of the seam, and from a copy on it (vertex 3 of the bottom
        // row is on x = ½; its copy is one of the appended vertices).
        let copy = (whole.n_vertices()..split.n_vertices())
            .find(|&v| original[v] == 3)
            .expect("the bottom row's seam vertex has a copy");
        for sources in [[1usize], [copy]] {
            let on_whole: Vec<usize> = sources.iter().map(|&s| original[s]).collect();
            let expected = whole.hops_within(&on_whole, 2);
            let mut by_vertex = vec![None; whole.n_vertices()];
            for &(v, h) in &expected {
                by_vertex[v as usize] = Some(h);
            }
            let found = split.hops_within(&sources, 2);
            assert_eq!(
                found.len(),
                (0..split.n_vertices()).filter(|&v| by_vertex[original[v]].is_some()).count()
            );
            for &(v, h) in &found {
                assert_eq!(Some(h), by_vertex[original[v as usize]], "vertex {v}");
            }
            assert!(found.windows(2).all(|w| w[0].1 <= w[1].1), "nearest first");
        }
    }

    #[test]
    fn sheets_that_touch_facing_apart_are_not_one_surface() {
        // Closed lips: two sheets lying on each other, one facing +y and one −y, meet along
        // the x axis at coincident vertices (0, 1 and 3, 4).
        let positions = vec![
            p(0.0, 0.0, 0.0),
            p(1.0, 0.0, 0.0),
            p(0.5, 0.0, -1.0),
            p(0.0, 0.0, 0.0),
            p(1.0, 0.0, 0.0),
            p(0.5, 0.0, -0.9),
        ];
        let lips = TriMesh::new(positions, vec![[0, 1, 2], [3, 5, 4]]).expect("valid");
        let n = lips.vertex_normals();
        assert!(n[0].dot(&n[3]) < 0.0, "they face apart: {n:?}");
        assert!(!lips.has_seams());
        assert_eq!((lips.representative(3), lips.representative(4)), (3, 4));
        assert_eq!(lips.boundary_edges().iter().map(|m| m.count_ones()).sum::<u32>(), 6);
        assert_eq!(lips.vertex_adjacency().neighbours(0), &[1, 2]);
    }

    #[test]
    fn closed_lips_with_their_linings_stay_two_lips() {
        // Each lip is its outer skin and its lining, indexed as one sheet along the lip's
        // edge (0–1 above, 2–3 below); the lips meet along it at coincident vertices, and
        // their outer skins go on across it, so only the index list tells them apart.
        let positions = vec![
            p(0.0, 0.0, 0.0),
            p(1.0, 0.0, 0.0),
            p(0.0, 0.0, 0.0),
            p(1.0, 0.0, 0.0),
            p(0.5, 1.0, 0.3),
            p(0.5, 0.2, -1.0),
            p(0.5, -1.0, 0.3),
            p(0.5, -0.2, -1.0),
        ];
        let upper = [[0, 1, 4], [1, 0, 5]];
        let lower = [[3, 2, 6], [2, 3, 7]];
        let lips = TriMesh::new(positions, [upper, lower].concat()).expect("valid");
        let n = lips.vertex_normals();
        assert!(n[4].dot(&n[6]) > 0.5, "the outer skins face alike: {n:?}");
        assert!(!lips.has_seams());
        assert_eq!((lips.representative(2), lips.representative(3)), (2, 3));
        assert_eq!(lips.vertex_adjacency().neighbours(0), &[1, 4, 5]);
    }

    /// `mesh` as a triangle soup (every triangle with its own three vertices, as a
    /// flat-shaded export writes it), and each soup vertex's original.
    fn soup_of(mesh: &TriMesh) -> (TriMesh, Vec<usize>) {
        let original: Vec<usize> = mesh.triangles().iter().flatten().map(|&v| v as usize).collect();
        let positions = original.iter().map(|&v| mesh.positions()[v]).collect();
        let triangles = (0..mesh.n_triangles() as u32).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]);
        (TriMesh::new(positions, triangles.collect()).expect("valid"), original)
    }

    /// The soup's topology is the mesh's: one point per original vertex, the same border,
    /// the same neighbours and normals.
    fn assert_welded_like(soup: &TriMesh, original: &[usize], mesh: &TriMesh) {
        let mut first = vec![usize::MAX; mesh.n_vertices()];
        for (v, &o) in original.iter().enumerate().rev() {
            first[o] = v;
        }
        for (v, &o) in original.iter().enumerate() {
            assert_eq!(soup.representative(v), first[o], "soup vertex {v} (vertex {o})");
        }
        let count = |m: &TriMesh| m.boundary_edges().iter().map(|b| b.count_ones()).sum::<u32>();
        assert_eq!(count(soup), count(mesh));
        let (soup_normals, normals) = (soup.vertex_normals(), mesh.vertex_normals());
        for (v, &o) in original.iter().enumerate() {
            assert!((soup_normals[v] - normals[o]).norm() < 1e-5, "normal of vertex {o}");
            let mut around: Vec<usize> = soup
                .vertex_adjacency()
                .neighbours(v)
                .iter()
                .map(|&u| original[u as usize])
                .collect();
            around.sort_unstable();
            around.dedup();
            let mut want: Vec<usize> =
                mesh.vertex_adjacency().neighbours(o).iter().map(|&u| u as usize).collect();
            want.sort_unstable();
            assert_eq!(around, want, "neighbours of vertex {o}");
        }
    }

    #[test]
    fn a_triangle_soup_is_welded_into_its_surface_even_over_a_sharp_ridge() {
        // Slopes of 75° meeting at x = ½: across the ridge the faces turn by 150°, so a
        // ridge vertex's copies have face normals far more than 90° apart.
        let flat = face_grid(6, 4);
        let slope = 75f32.to_radians().tan();
        let ridge: Vec<Point3> = flat
            .positions()
            .iter()
            .map(|p| Point3::new(p.x, p.y, -slope * (p.x - 0.5).abs()))
            .collect();
        let ridge = flat.with_positions(ridge).expect("finite");
        for mesh in [ridge, icosphere(2)] {
            let (soup, original) = soup_of(&mesh);
            assert!(soup.has_seams());
            assert_welded_like(&soup, &original, &mesh);
        }
    }

    #[test]
    fn a_soup_face_wound_against_its_neighbours_is_still_welded_to_them() {
        let sphere = icosphere(1);
        let mut flipped = sphere.triangles().to_vec();
        flipped[7] = [flipped[7][0], flipped[7][2], flipped[7][1]];
        let flipped = sphere.with_triangles(flipped);
        let (soup, original) = soup_of(&flipped);
        assert_welded_like(&soup, &original, &flipped);
        assert!(soup.boundary_edges().iter().all(|&b| b == 0), "closed, as the sphere");
    }

    #[test]
    fn faces_wound_against_their_neighbours_are_turned_back_piece_by_piece() {
        let sphere = icosphere(2);
        let grid = face_grid(4, 4);
        // Two pieces: the sphere, and a grid beside it wound the other way round.
        let offset = sphere.n_vertices() as u32;
        let mut positions = sphere.positions().to_vec();
        positions.extend(grid.positions().iter().map(|p| p + Vector3::new(3.0, 0.0, 0.0)));
        let mut triangles = sphere.triangles().to_vec();
        triangles
            .extend(grid.triangles().iter().map(|t| [t[0] + offset, t[2] + offset, t[1] + offset]));
        let both = TriMesh::new(positions, triangles).expect("valid");
        assert!(both.consistently_wound().is_none(), "each piece is consistent");
        // Every third face of each piece turned over: a minority, turned back.
        let mut scrambled = both.triangles().to_vec();
        for t in scrambled.iter_mut().step_by(3) {
            *t = [t[0], t[2], t[1]];
        }
        let turned_over = scrambled.len().div_ceil(3);
        let (fixed, turned) =
            both.with_triangles(scrambled).consistently_wound().expect("some disagree");
        assert_eq!(turned, turned_over);
        assert_eq!(fixed.triangles(), both.triangles());
    }

    /// A 4×4 grid and, beside it, a 2×2 grid a fifth its size, as one mesh.
    fn big_and_small_sheet() -> TriMesh {
        let (big, small) = (face_grid(4, 4), face_grid(2, 2));
        let offset = big.n_vertices() as u32;
        let mut positions = big.positions().to_vec();
        positions.extend(
            small.positions().iter().map(|p| Point3::new(0.2f32.mul_add(p.x, 2.0), 0.2 * p.y, 0.0)),
        );
        let mut triangles = big.triangles().to_vec();
        triangles.extend(small.triangles().iter().map(|t| t.map(|v| v + offset)));
        TriMesh::new(positions, triangles).expect("valid")
    }

    #[test]
    fn the_longest_border_loop_is_the_outline_of_the_larger_sheet() {
        let mesh = big_and_small_sheet();
        let border = Border::of(&mesh);
        let longest = border.longest_loop(&mesh);
        // The 4×4 grid's outline: 16 of its 25 vertices, none of the small sheet's.
        assert_eq!(longest.len(), 16);
        assert!(longest.iter().all(|&v| v < 25));
        assert!(longest.iter().all(|&v| border.has_vertex(v as usize)));
        assert!(Border::of(&icosphere(1)).longest_loop(&icosphere(1)).is_empty());
    }

    #[test]
    fn border_loops_are_each_sheets_outline_with_its_length() {
        let mesh = big_and_small_sheet();
        let loops = Border::of(&mesh).loops(&mesh);
        assert_eq!(loops.len(), 2);
        // In the order of their lowest vertex: the 4×4 grid (unit square, perimeter 4),
        // then the small sheet (a fifth of it: 8 of its 9 vertices, perimeter 0.8).
        assert_eq!(loops[0].vertices.len(), 16);
        assert!((loops[0].length - 4.0).abs() < 1e-5, "{}", loops[0].length);
        assert_eq!(loops[1].vertices, (25..34).filter(|&v| v != 29).collect::<Vec<u32>>());
        assert!((loops[1].length - 0.8).abs() < 1e-5, "{}", loops[1].length);
        assert!(Border::of(&icosphere(1)).loops(&icosphere(1)).is_empty());
    }

    #[test]
    fn creases_are_the_fold_of_a_tent_not_its_flat_sides() {
        let flat = face_grid(4, 2);
        let tent: Vec<Point3> =
            flat.positions().iter().map(|p| Point3::new(p.x, p.y, -(p.x - 0.5).abs())).collect();
        let tent = flat.with_positions(tent).expect("finite");
        // The two slopes meet at 90°: a crease at 60°, none at 100°.
        let creases = tent.crease_edges(60f32.to_radians().cos());
        assert_eq!(creases.len(), 2, "the two edges along x = 1/2: {creases:?}");
        for &(t, k, u) in &creases {
            let tri = tent.triangles()[t as usize];
            let (a, b) = (tri[k as usize] as usize, tri[(k as usize + 1) % 3] as usize);
            assert!((tent.positions()[a].x - 0.5).abs() < 1e-6);
            assert!((tent.positions()[b].x - 0.5).abs() < 1e-6);
            assert_ne!(t, u);
        }
        assert!(tent.crease_edges(100f32.to_radians().cos()).is_empty());
        assert!(flat.crease_edges(0.999).is_empty());
    }

    #[test]
    fn icosphere_is_closed_and_outward() {
        let mesh = icosphere(2);
        let adjacency = mesh.vertex_adjacency();
        // Euler: V − E + F = 2 for a closed genus-0 surface.
        let euler =
            mesh.n_vertices() as i64 - adjacency.n_edges() as i64 + mesh.n_triangles() as i64;
        assert_eq!(euler, 2);
        for (q, n) in mesh.positions().iter().zip(mesh.vertex_normals()) {
            assert!(n.dot(&q.coords) > 0.9, "normals point outwards");
        }
        for v in 0..adjacency.n_vertices() {
            let row = adjacency.neighbours(v);
            assert!(row.windows(2).all(|w| w[0] < w[1]), "sorted and unique");
        }
    }

    #[test]
    fn face_grid_faces_plus_z() {
        let mesh = face_grid(3, 2);
        assert_eq!(mesh.n_vertices(), 12);
        assert_eq!(mesh.n_triangles(), 12);
        for t in 0..mesh.n_triangles() {
            assert!(mesh.face_normal(t).z > 0.0);
        }
    }
}
