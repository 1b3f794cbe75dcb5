//! [`MeshBvh`]: a bounding volume hierarchy over a mesh's triangles, and the exact
//! nearest-surface-point query on it.
//!
//! Build: an `obvhs` BVH2 over the triangles' axis-aligned boxes: PLOC (Meister and
//! Bittner, "Parallel Locally-Ordered Clustering for BVH Construction", IEEE TVCG 2018;
//! Morton-sorted, `O(n log n)`, parallel for large meshes) plus a light pass of parallel
//! reinsertion (Meister and Bittner, Eurographics 2018). It is then flattened into a
//! query layout of our own, where every subtree of at most eight triangles becomes a leaf:
//! each inner node is one 64-byte cache line holding *both* children's boxes, and each
//! leaf's triangle corners are copied contiguously in tree order, so a query touches one
//! line per inner node and reads a leaf's triangles without chasing vertex indices.
//!
//! Query: `obvhs` only traverses rays, so the nearest-point search is written here, a
//! depth-first branch-and-bound descent (Ericson, *Real-Time Collision Detection* §6.4;
//! the pruning rule of Roussopoulos et al. 1995):
//!
//! 1. start with the best squared distance `best = max_distance²` (∞ for
//!    [`MeshBvh::closest`]);
//! 2. pop a subtree with its box distance `d²`; skip it if `d² > best`;
//! 3. at a leaf, skip each triangle whose own box is farther than `best`, otherwise
//!    compute its exact closest point
//!    ([`closest_point_on_triangle`](crate::geometry::closest::closest_point_on_triangle),
//!    Ericson §5.1.5) and
//!    keep it if it is nearer, or equally near with a lower triangle index;
//! 4. at an inner node, push the farther child, then the nearer, so the nearer is searched
//!    first and tightens `best` early.
//!
//! The stack is a fixed-capacity array on the call stack (the tree depth is measured at
//! build time), so a query never allocates. [`MeshBvh::closest_points`] also visits the
//! queries in Morton order (and writes each answer back to its own slot), so consecutive
//! queries reuse the same cache lines on meshes far larger than the cache, and starts
//! each search with `best` = the squared distance to the previous answer of the same
//! task (a surface point, so an upper bound of the answer): it prunes from the first box
//! on, which matters most for points deep under the surface (teeth, eyeballs).
//!
//! Invariants and determinism:
//! - the result equals a brute-force scan over all triangles with the same tie-break
//!   (lowest triangle index among equally near triangles), so it depends neither on the
//!   tree's shape, nor on the query order, nor on the thread count;
//! - a [`MeshBvh`] answers queries for the mesh it was built from (it keeps a copy of the
//!   triangle corners); rebuild it after [`TriMesh::with_positions`].
//!
//! Measured (release build, 2 cores shared with other work): 20k triangles build in
//! ~5 ms and answer 11k near-surface queries in ~5 ms; 2M triangles build in ~0.8 s and
//! answer 1M queries in 0.6–2 s (on the surface to 2% of the mesh size away; the cost
//! grows with the query distance over the triangle size).
//!
//! This is the only module that uses `glam` and the only nalgebra↔glam conversion.

use glam::Vec3A;
use obvhs::aabb::Aabb;
use obvhs::bvh2::Bvh2;
use obvhs::bvh2::reinsertion::ReinsertionOptimizer;
use obvhs::ploc::{PlocBuilder, PlocSearchDistance, SortPrecision};
use rayon::prelude::*;

use crate::geometry::closest::{
    SurfacePoint, closest_point_on_classified_triangle, is_degenerate_triangle,
};
use crate::geometry::math::Point3;
use crate::geometry::mesh::TriMesh;

/// Capacity of the on-stack traversal stack. Trees deeper than `STACK_CAPACITY - 2` (only
/// pathological inputs produce them) fall back to a heap stack allocated once per query
/// (single queries) or once per rayon work split (batches).
const STACK_CAPACITY: usize = 96;

/// Subtrees of at most this many triangles become one leaf (4–12 measured alike; 8 keeps
/// the node count low).
const MAX_PRIMS_PER_LEAF: u32 = 8;

/// Fraction of nodes the reinsertion optimiser revisits (obvhs' "very fast build" setting).
const REINSERTION_RATIO: f32 = 0.01;

/// Marks a degenerate triangle in `MeshBvh::triangle_ids` (triangle indices stay below
/// `u32::MAX / 6`, so the top bit is free).
const DEGENERATE_FLAG: u32 = 1 << 31;

/// Batches at least this large are visited in Morton order.
const MORTON_ORDER_MIN_QUERIES: usize = 4096;

/// An axis-aligned box as `[min, max]` corners, in plain arrays so nodes pack tightly.
type Bounds = [[f32; 3]; 2];

/// A reference to a subtree: an inner node (`n_prims == 0`, `index` into `nodes`) or a
/// leaf (`n_prims > 0`, triangles `index..index + n_prims` of `corners` / `triangle_ids`).
#[derive(Clone, Copy, Default, Debug)]
struct Child {
    index: u32,
    n_prims: u32,
}

/// An inner node: both children's boxes and references, one cache line.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(64))]
struct Node {
    bounds: [Bounds; 2],
    children: [Child; 2],
}

/// A BVH over the triangles of one [`TriMesh`], laid out for nearest-point queries.
///
/// # Invariants
/// - `root` references the whole tree (a single leaf for tiny meshes, then `nodes` is
///   empty); every inner `Child` indexes `nodes`, every leaf `Child` a range of
///   `corners` / `triangle_ids`;
/// - every box contains the triangles below it; `corners[s]` are the corners of triangle
///   `triangle_ids[s]`, bit-identical to the mesh's;
/// - `depth` is the maximum number of inner nodes on a root-to-leaf path.
#[derive(Clone)]
pub struct MeshBvh {
    nodes: Vec<Node>,
    root: Child,
    root_bounds: Bounds,
    /// Triangle corners in leaf order, so a leaf reads one contiguous run.
    corners: Vec<[Point3; 3]>,
    /// The mesh triangle index of each leaf slot, with [`DEGENERATE_FLAG`] set for
    /// triangles [`is_degenerate_triangle`] classifies as degenerate (cached so the query
    /// skips that test).
    triangle_ids: Vec<u32>,
    /// Triangle count of the mesh this was built from, to catch a mismatched mesh.
    n_triangles: usize,
    depth: usize,
    /// Corner 0 of triangle 0, the documented answer for a non-finite query.
    fallback_point: Point3,
}

impl std::fmt::Debug for MeshBvh {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MeshBvh")
            .field("n_nodes", &self.nodes.len())
            .field("n_triangles", &self.n_triangles)
            .field("depth", &self.depth)
            .finish_non_exhaustive()
    }
}

/// One pending subtree of the traversal with its box's squared distance.
#[derive(Clone, Copy, Default)]
struct Pending {
    child: Child,
    d2: f32,
}

/// The best candidate so far.
#[derive(Clone, Copy)]
struct Best {
    d2: f32,
    triangle: u32,
    point: Point3,
    bary: [f32; 3],
}

/// Squared distance from `q` to the box (0 inside).
#[inline(always)]
fn box_distance2(bounds: &Bounds, q: Vec3A) -> f32 {
    let lo = Vec3A::from_array(bounds[0]);
    let hi = Vec3A::from_array(bounds[1]);
    let d = (lo - q).max(q - hi).max(Vec3A::ZERO);
    d.length_squared()
}

#[inline(always)]
fn to_glam(p: &Point3) -> Vec3A {
    Vec3A::new(p.x, p.y, p.z)
}

#[inline(always)]
fn aabb_to_bounds(aabb: &Aabb) -> Bounds {
    [aabb.min.to_array(), aabb.max.to_array()]
}

/// Squared distance from `q` to the box of one triangle.
#[inline(always)]
fn triangle_box_distance2(corners: &[Point3; 3], q: Vec3A) -> f32 {
    let [a, b, c] = corners.map(|p| to_glam(&p));
    let d = (a.min(b).min(c) - q).max(q - a.max(b).max(c)).max(Vec3A::ZERO);
    d.length_squared()
}

impl MeshBvh {
    /// Builds the BVH over `mesh`'s triangles (see the module docs): triangle boxes in
    /// parallel, PLOC, reinsertion, then the flattening into the query layout (subtrees of
    /// at most eight triangles become leaves). `O(n log n)`. Degenerate triangles get flat or
    /// point boxes, which the builder and the query both handle.
    ///
    /// ```
    /// use rigtransfer::geometry::bvh::MeshBvh;
    /// use rigtransfer::geometry::math::Point3;
    /// use rigtransfer::geometry::test_util::face_grid;
    /// let mesh = face_grid(4, 4);
    /// let bvh = MeshBvh::build(&mesh);
    /// let hit = bvh.closest(&mesh, Point3::new(0.3, 0.6, 2.0));
    /// assert!((hit.distance - 2.0).abs() < 1e-6);
    /// assert!((hit.point - Point3::new(0.3, 0.6, 0.0)).norm() < 1e-6);
    /// ```
    #[must_use]
    pub fn build(mesh: &TriMesh) -> Self {
        let n = mesh.n_triangles();
        let aabbs: Vec<Aabb> = (0..n)
            .into_par_iter()
            .map(|t| {
                let [a, b, c] = mesh.triangle_points(t).map(|p| to_glam(&p));
                Aabb::new(a.min(b).min(c), a.max(b).max(c))
            })
            .collect();
        // The mesh constructor bounds the triangle count well below u32::MAX.
        let indices: Vec<u32> = (0..n as u32).collect();
        // PLOC's minimum search distance builds fastest; for nearest-point queries the
        // tree quality of larger distances did not pay for their build time (measured on
        // 20k–2M triangle meshes).
        let mut bvh: Bvh2 = PlocBuilder::with_capacity(n).build(
            PlocSearchDistance::Minimum,
            &aabbs,
            indices,
            SortPrecision::U64,
            0,
        );
        ReinsertionOptimizer::default().run(&mut bvh, REINSERTION_RATIO, None);
        Self::flatten(&bvh, mesh, MAX_PRIMS_PER_LEAF)
    }

    /// Converts an obvhs BVH2 into the query layout, depth first, turning every subtree
    /// of at most `max_leaf` triangles into one leaf.
    fn flatten(bvh: &Bvh2, mesh: &TriMesh, max_leaf: u32) -> Self {
        let n_triangles = mesh.n_triangles();
        let counts = subtree_counts(bvh);
        let mut corners = Vec::with_capacity(n_triangles);
        let mut triangle_ids = Vec::with_capacity(n_triangles);
        let mut nodes: Vec<Node> = Vec::with_capacity(bvh.nodes.len() / 2 + 1);
        // Pending obvhs inner nodes: (obvhs index, our node index, depth).
        let mut work: Vec<(usize, usize, usize)> = Vec::new();
        let mut subtree: Vec<usize> = Vec::new();
        let mut depth = 0;
        let mut reference = |obvhs_idx: usize,
                             level: usize,
                             nodes: &mut Vec<Node>,
                             work: &mut Vec<_>|
         -> Child {
            if counts[obvhs_idx] > max_leaf && !bvh.nodes[obvhs_idx].is_leaf() {
                let index = nodes.len();
                nodes.push(Node { bounds: [[[0.0; 3]; 2]; 2], children: [Child::default(); 2] });
                work.push((obvhs_idx, index, level + 1));
                return Child { index: index as u32, n_prims: 0 };
            }
            // A leaf: gather the subtree's triangles in depth-first order.
            let first = triangle_ids.len() as u32;
            subtree.push(obvhs_idx);
            while let Some(i) = subtree.pop() {
                let node = &bvh.nodes[i];
                if node.is_leaf() {
                    let range =
                        node.first_index as usize..(node.first_index + node.prim_count) as usize;
                    for &t in &bvh.primitive_indices[range] {
                        let [a, b, c] = mesh.triangle_points(t as usize);
                        let flag =
                            if is_degenerate_triangle(&a, &b, &c) { DEGENERATE_FLAG } else { 0 };
                        triangle_ids.push(t | flag);
                        corners.push([a, b, c]);
                    }
                } else {
                    subtree.push(node.first_index as usize + 1);
                    subtree.push(node.first_index as usize);
                }
            }
            Child { index: first, n_prims: counts[obvhs_idx] }
        };
        let root = reference(0, 0, &mut nodes, &mut work);
        let root_bounds = aabb_to_bounds(bvh.nodes[0].aabb());
        while let Some((obvhs_idx, index, level)) = work.pop() {
            depth = depth.max(level);
            let first = bvh.nodes[obvhs_idx].first_index as usize;
            let mut node = Node { bounds: [[[0.0; 3]; 2]; 2], children: [Child::default(); 2] };
            for k in 0..2 {
                node.bounds[k] = aabb_to_bounds(bvh.nodes[first + k].aabb());
                node.children[k] = reference(first + k, level, &mut nodes, &mut work);
            }
            nodes[index] = node;
        }
        debug_assert_eq!(triangle_ids.len(), n_triangles);
        let fallback_point = mesh.triangle_points(0)[0];
        Self { nodes, root, root_bounds, corners, triangle_ids, n_triangles, depth, fallback_point }
    }

    /// Number of inner nodes.
    #[must_use]
    pub fn n_nodes(&self) -> usize {
        self.nodes.len()
    }

    /// Maximum number of inner nodes on a root-to-leaf path.
    #[must_use]
    pub fn depth(&self) -> usize {
        self.depth
    }

    /// The nearest point of `mesh`'s surface to `query`.
    ///
    /// Exact (see the module documentation); among equally near triangles the lowest index
    /// wins. A non-finite `query` has no meaningful answer: it returns corner 0 of
    /// triangle 0 with `distance = f32::INFINITY`, which callers can test with
    /// `distance.is_finite()`.
    ///
    /// # Panics
    /// If `mesh` has a different triangle count than the mesh the BVH was built from (a
    /// caller bug: a BVH belongs to one mesh).
    ///
    /// ```
    /// use rigtransfer::geometry::bvh::MeshBvh;
    /// use rigtransfer::geometry::math::Point3;
    /// use rigtransfer::geometry::test_util::icosphere;
    /// let sphere = icosphere(3);
    /// let bvh = MeshBvh::build(&sphere);
    /// let hit = bvh.closest(&sphere, Point3::new(0.0, 3.0, 0.0));
    /// assert!((hit.distance - 2.0).abs() < 1e-3);
    /// assert!((hit.bary.iter().sum::<f32>() - 1.0).abs() < 1e-5);
    /// ```
    #[must_use]
    pub fn closest(&self, mesh: &TriMesh, query: Point3) -> SurfacePoint {
        self.closest_within(mesh, query, f32::INFINITY).unwrap_or_else(|| self.no_answer())
    }

    /// The nearest surface point within `max_distance` (inclusive) of `query`, or `None`
    /// if the surface is farther, or `query` is not finite, or `max_distance` is negative
    /// or NaN.
    ///
    /// Pruning starts at `max_distance²`, so a small radius makes the query cheaper.
    ///
    /// # Panics
    /// If `mesh` is not the mesh the BVH was built from (different triangle count).
    ///
    /// ```
    /// use rigtransfer::geometry::bvh::MeshBvh;
    /// use rigtransfer::geometry::math::Point3;
    /// use rigtransfer::geometry::test_util::face_grid;
    /// let mesh = face_grid(2, 2);
    /// let bvh = MeshBvh::build(&mesh);
    /// assert!(bvh.closest_within(&mesh, Point3::new(0.5, 0.5, 1.0), 0.5).is_none());
    /// assert!(bvh.closest_within(&mesh, Point3::new(0.5, 0.5, 1.0), 1.0).is_some());
    /// ```
    #[must_use]
    pub fn closest_within(
        &self,
        mesh: &TriMesh,
        query: Point3,
        max_distance: f32,
    ) -> Option<SurfacePoint> {
        assert_eq!(mesh.n_triangles(), self.n_triangles, "MeshBvh queried with a different mesh");
        if self.depth + 2 <= STACK_CAPACITY {
            let mut stack = [Pending::default(); STACK_CAPACITY];
            self.search(query, max_distance, &mut stack, |_| true)
        } else {
            let mut stack = vec![Pending::default(); self.depth + 2];
            self.search(query, max_distance, &mut stack, |_| true)
        }
    }

    /// [`MeshBvh::closest`] for every query, in parallel (rayon). The output is in query
    /// order and does not depend on the thread count; large batches are visited in Morton
    /// order for cache locality.
    ///
    /// # Panics
    /// If `mesh` is not the mesh the BVH was built from (different triangle count).
    ///
    /// ```
    /// use rigtransfer::geometry::bvh::MeshBvh;
    /// use rigtransfer::geometry::math::Point3;
    /// use rigtransfer::geometry::test_util::face_grid;
    /// let mesh = face_grid(3, 3);
    /// let bvh = MeshBvh::build(&mesh);
    /// let hits = bvh.closest_points(&mesh, &[Point3::new(0.5, 0.5, 1.0), Point3::new(2.0, 0.5, 0.0)]);
    /// assert!((hits[0].distance - 1.0).abs() < 1e-6);
    /// assert!((hits[1].point - Point3::new(1.0, 0.5, 0.0)).norm() < 1e-6);
    /// ```
    #[must_use]
    pub fn closest_points(&self, mesh: &TriMesh, queries: &[Point3]) -> Vec<SurfacePoint> {
        assert_eq!(mesh.n_triangles(), self.n_triangles, "MeshBvh queried with a different mesh");
        // Each task answers its run of queries in turn and bounds every search by the
        // distance to the previous answer, a point of the surface: consecutive queries
        // are neighbours (the caller's order, or Morton order), so the bound is nearly
        // tight even for points deep under the surface (teeth, eyeballs), where an
        // unbounded search opens many boxes before it finds anything. The answer is the
        // same: the bound is at least the nearest distance, so every triangle as near as
        // the answer is still visited and the lowest-index rule still decides ties.
        let answer = |(stack, last): &mut (Vec<Pending>, Option<Point3>), q: Point3| {
            let hit = match last {
                Some(hint) => self.search_near(q, *hint, stack),
                None => self
                    .search(q, f32::INFINITY, stack, |_| true)
                    .unwrap_or_else(|| self.no_answer()),
            };
            if hit.distance.is_finite() {
                *last = Some(hit.point);
            }
            hit
        };
        let capacity = (self.depth + 2).max(STACK_CAPACITY);
        let init = || (vec![Pending::default(); capacity], None);
        if queries.len() < MORTON_ORDER_MIN_QUERIES {
            return queries.par_iter().map_init(init, |state, &q| answer(state, q)).collect();
        }
        let order = morton_order(queries);
        let sorted: Vec<SurfacePoint> =
            order.par_iter().map_init(init, |state, &i| answer(state, queries[i])).collect();
        let mut out = vec![self.no_answer(); queries.len()];
        for (&i, hit) in order.iter().zip(sorted) {
            out[i] = hit;
        }
        out
    }

    /// [`MeshBvh::closest_points`] when a point of the surface near each query is already
    /// known (`on_surface[i]`, e.g. the previous answer for a query that moved a little):
    /// the search starts with that point's distance as its bound, so it visits only the
    /// boxes nearer than it. Same answers as [`MeshBvh::closest_points`] (up to ties).
    ///
    /// # Panics
    /// If `mesh` is not the mesh the BVH was built from, or the slices differ in length.
    ///
    /// ```
    /// use rigtransfer::geometry::bvh::MeshBvh;
    /// use rigtransfer::geometry::math::Point3;
    /// use rigtransfer::geometry::test_util::face_grid;
    /// let mesh = face_grid(3, 3);
    /// let bvh = MeshBvh::build(&mesh);
    /// let q = [Point3::new(0.5, 0.5, 1.0)];
    /// let near = bvh.closest_points_near(&mesh, &q, &[Point3::new(0.9, 0.9, 0.0)]);
    /// assert!((near[0].point - Point3::new(0.5, 0.5, 0.0)).norm() < 1e-6);
    /// ```
    #[must_use]
    pub fn closest_points_near(
        &self,
        mesh: &TriMesh,
        queries: &[Point3],
        on_surface: &[Point3],
    ) -> Vec<SurfacePoint> {
        assert_eq!(mesh.n_triangles(), self.n_triangles, "MeshBvh queried with a different mesh");
        assert_eq!(queries.len(), on_surface.len(), "one surface point per query");
        let capacity = (self.depth + 2).max(STACK_CAPACITY);
        queries
            .par_iter()
            .zip(on_surface)
            .map_init(
                || vec![Pending::default(); capacity],
                |stack, (&q, &hint)| self.search_near(q, hint, stack),
            )
            .collect()
    }

    /// [`MeshBvh::closest_points_near`] for one query: the nearest surface point, found
    /// with the distance to `on_surface` (a point of the surface near `query`) as the
    /// search's first bound.
    ///
    /// # Panics
    /// If `mesh` is not the mesh the BVH was built from (different triangle count).
    #[must_use]
    pub fn closest_near(&self, mesh: &TriMesh, query: Point3, on_surface: Point3) -> SurfacePoint {
        assert_eq!(mesh.n_triangles(), self.n_triangles, "MeshBvh queried with a different mesh");
        let mut stack = vec![Pending::default(); (self.depth + 2).max(STACK_CAPACITY)];
        self.search_near(query, on_surface, &mut stack)
    }

    /// The bounded search from a known surface point, falling back to an unbounded one.
    fn search_near(&self, query: Point3, hint: Point3, stack: &mut [Pending]) -> SurfacePoint {
        // Slack for the rounding of the hint's own distance.
        let bound = (query - hint).norm().mul_add(1.0 + 1e-4, f32::EPSILON);
        self.search(query, bound, stack, |_| true)
            .or_else(|| self.search(query, f32::INFINITY, stack, |_| true))
            .unwrap_or_else(|| self.no_answer())
    }

    /// For every query `i`, the nearest point within `max_distance` on a triangle `t` with
    /// `accept(i, t)`, or `None` where no accepted triangle is that near. In parallel, in
    /// query order; the answer does not depend on the thread count.
    ///
    /// A filtered query prunes with the accepted triangles only, so it costs more than
    /// [`MeshBvh::closest_points`] when the nearest triangles are rejected; a finite
    /// `max_distance` bounds that cost.
    ///
    /// # Panics
    /// If `mesh` is not the mesh the BVH was built from (different triangle count).
    ///
    /// ```
    /// use rigtransfer::geometry::bvh::MeshBvh;
    /// use rigtransfer::geometry::math::Point3;
    /// use rigtransfer::geometry::test_util::face_grid;
    /// let mesh = face_grid(2, 2); // two triangles per unit cell
    /// let bvh = MeshBvh::build(&mesh);
    /// let q = [Point3::new(0.2, 0.2, 0.5)];
    /// let any = bvh.closest_points_where(&mesh, &q, 1.0, |_, _| true);
    /// let others = bvh.closest_points_where(&mesh, &q, 1.0, |_, t| t != any[0].unwrap().triangle);
    /// assert!(others[0].unwrap().triangle != any[0].unwrap().triangle);
    /// assert!(bvh.closest_points_where(&mesh, &q, 1.0, |_, _| false)[0].is_none());
    /// ```
    #[must_use]
    pub fn closest_points_where<F>(
        &self,
        mesh: &TriMesh,
        queries: &[Point3],
        max_distance: f32,
        accept: F,
    ) -> Vec<Option<SurfacePoint>>
    where
        F: Fn(usize, u32) -> bool + Sync,
    {
        assert_eq!(mesh.n_triangles(), self.n_triangles, "MeshBvh queried with a different mesh");
        let capacity = (self.depth + 2).max(STACK_CAPACITY);
        queries
            .par_iter()
            .enumerate()
            .map_init(
                || vec![Pending::default(); capacity],
                |stack, (i, &q)| self.search(q, max_distance, stack, |t| accept(i, t)),
            )
            .collect()
    }

    /// The branch-and-bound search over the triangles `accept` admits; `stack` must hold at
    /// least `depth + 2` entries.
    #[inline]
    fn search(
        &self,
        query: Point3,
        max_distance: f32,
        stack: &mut [Pending],
        accept: impl Fn(u32) -> bool,
    ) -> Option<SurfacePoint> {
        debug_assert!(stack.len() >= self.depth + 2);
        if !query.coords.iter().all(|x| x.is_finite())
            || max_distance.is_nan()
            || max_distance < 0.0
        {
            return None;
        }
        let q = to_glam(&query);
        let mut best = Best {
            d2: max_distance * max_distance,
            triangle: u32::MAX,
            point: query,
            bary: [1.0, 0.0, 0.0],
        };
        let mut len = 0usize;
        stack[len] = Pending { child: self.root, d2: box_distance2(&self.root_bounds, q) };
        len += 1;
        while len > 0 {
            len -= 1;
            let Pending { child, d2 } = stack[len];
            // Prune: this box cannot hold anything nearer (ties are still visited so the
            // lowest-index rule sees every equally near triangle).
            if d2 > best.d2 {
                continue;
            }
            if child.n_prims > 0 {
                let range = child.index as usize..(child.index + child.n_prims) as usize;
                for (corners, &id) in
                    self.corners[range.clone()].iter().zip(&self.triangle_ids[range])
                {
                    if triangle_box_distance2(corners, q) > best.d2 {
                        continue;
                    }
                    let triangle = id & !DEGENERATE_FLAG;
                    if !accept(triangle) {
                        continue;
                    }
                    let [a, b, c] = *corners;
                    let degenerate = id & DEGENERATE_FLAG != 0;
                    let (point, bary) =
                        closest_point_on_classified_triangle(query, a, b, c, degenerate);
                    let d2 = (query - point).norm_squared();
                    if d2 < best.d2 || (d2 == best.d2 && triangle < best.triangle) {
                        best = Best { d2, triangle, point, bary };
                    }
                }
            } else {
                let node = &self.nodes[child.index as usize];
                let d = [box_distance2(&node.bounds[0], q), box_distance2(&node.bounds[1], q)];
                let (near, far) = if d[0] <= d[1] { (0, 1) } else { (1, 0) };
                if d[far] <= best.d2 {
                    stack[len] = Pending { child: node.children[far], d2: d[far] };
                    len += 1;
                }
                if d[near] <= best.d2 {
                    stack[len] = Pending { child: node.children[near], d2: d[near] };
                    len += 1;
                }
            }
        }
        (best.triangle != u32::MAX).then(|| SurfacePoint {
            triangle: best.triangle,
            bary: best.bary,
            point: best.point,
            distance: best.d2.sqrt(),
        })
    }

    /// The documented answer for a non-finite query: corner 0 of triangle 0, infinitely
    /// far.
    fn no_answer(&self) -> SurfacePoint {
        SurfacePoint {
            triangle: 0,
            bary: [1.0, 0.0, 0.0],
            point: self.fallback_point,
            distance: f32::INFINITY,
        }
    }
}

/// Number of triangles under every obvhs node (iterative post-order).
fn subtree_counts(bvh: &Bvh2) -> Vec<u32> {
    let mut counts = vec![0u32; bvh.nodes.len()];
    // (node, children done?)
    let mut stack = vec![(0usize, false)];
    while let Some((i, done)) = stack.pop() {
        let node = &bvh.nodes[i];
        if node.is_leaf() {
            counts[i] = node.prim_count;
        } else if done {
            let first = node.first_index as usize;
            counts[i] = counts[first] + counts[first + 1];
        } else {
            stack.push((i, true));
            stack.push((node.first_index as usize, false));
            stack.push((node.first_index as usize + 1, false));
        }
    }
    counts
}

/// Query indices sorted by the Morton code of their position in the queries' bounding box
/// (10 bits per axis; ties by index), for cache-friendly batch traversal. Non-finite
/// queries sort first.
fn morton_order(queries: &[Point3]) -> Vec<usize> {
    let finite = |p: &&Point3| p.coords.iter().all(|x| x.is_finite());
    let (lo, hi) = queries
        .iter()
        .filter(finite)
        .fold((Vec3A::splat(f32::INFINITY), Vec3A::splat(f32::NEG_INFINITY)), |(lo, hi), p| {
            (lo.min(to_glam(p)), hi.max(to_glam(p)))
        });
    let extent = (hi - lo).max(Vec3A::splat(f32::MIN_POSITIVE));
    let scale = Vec3A::splat(1023.0) / extent;
    let mut keyed: Vec<(u32, usize)> = queries
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let key = if finite(&p) {
                let cell = ((to_glam(p) - lo) * scale).clamp(Vec3A::ZERO, Vec3A::splat(1023.0));
                spread_bits(cell.x as u32)
                    | (spread_bits(cell.y as u32) << 1)
                    | (spread_bits(cell.z as u32) << 2)
            } else {
                0
            };
            (key, i)
        })
        .collect();
    keyed.par_sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// Spreads the low 10 bits of `v` to every third bit (the 3D Morton interleave).
#[inline]
fn spread_bits(v: u32) -> u32 {
    let mut x = v & 0x3ff;
    x = (x | (x << 16)) & 0x0300_00ff;
    x = (x | (x << 8)) & 0x0300_f00f;
    x = (x | (x << 4)) & 0x030c_30c3;
    x = (x | (x << 2)) & 0x0924_9249;
    x
}

/// Brute-force reference for tests: scan every triangle, same tie-break.
#[cfg(test)]
pub(crate) fn closest_brute_force(mesh: &TriMesh, query: Point3) -> SurfacePoint {
    let mut best: Option<(f32, SurfacePoint)> = None;
    for t in 0..mesh.n_triangles() {
        let [a, b, c] = mesh.triangle_points(t);
        let (point, bary) = crate::geometry::closest::closest_point_on_triangle(query, a, b, c);
        let d2 = (query - point).norm_squared();
        if best.is_none_or(|(bd2, _)| d2 < bd2) {
            best =
                Some((d2, SurfacePoint { triangle: t as u32, bary, point, distance: d2.sqrt() }));
        }
    }
    best.expect("a mesh has at least one triangle").1
}

#[cfg(test)]
#[expect(clippy::suboptimal_flops, reason = "test arithmetic, not a hot path")]
mod tests {
    use super::*;
    use crate::geometry::math::Vector3;
    use crate::geometry::test_util::{Lcg, face_grid, icosphere, random_soup};

    fn check_against_brute_force(mesh: &TriMesh, queries: &[Point3]) {
        let bvh = MeshBvh::build(mesh);
        let hits = bvh.closest_points(mesh, queries);
        for (q, hit) in queries.iter().zip(&hits) {
            let reference = closest_brute_force(mesh, *q);
            assert!(
                (hit.distance - reference.distance).abs() <= 1e-6,
                "query {q:?}: bvh {hit:?} vs brute force {reference:?}"
            );
            if hit.distance != reference.distance {
                continue;
            }
            assert_eq!(hit.triangle, reference.triangle, "tie-break for {q:?}");
            assert!((hit.bary.iter().sum::<f32>() - 1.0).abs() < 1e-5);
            assert!((hit.distance - (q - hit.point).norm()).abs() < 1e-6);
        }
    }

    #[test]
    fn one_triangle() {
        let mesh = TriMesh::new(
            vec![Point3::origin(), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0)],
            vec![[0, 1, 2]],
        )
        .expect("valid");
        let bvh = MeshBvh::build(&mesh);
        assert_eq!(bvh.depth(), 0);
        let hit = bvh.closest(&mesh, Point3::new(2.0, 2.0, 0.0));
        assert_eq!(hit.triangle, 0);
        assert!((hit.point - Point3::new(0.5, 0.5, 0.0)).norm() < 1e-6);
        assert!((hit.distance - 1.5 * 2f32.sqrt()).abs() < 1e-6);
    }

    #[test]
    fn zero_area_only_mesh() {
        let p = Point3::new(1.0, 2.0, 3.0);
        let mesh = TriMesh::new(vec![p, p, p], vec![[0, 1, 2], [2, 1, 0]]).expect("accepted");
        let bvh = MeshBvh::build(&mesh);
        let hit = bvh.closest(&mesh, Point3::origin());
        assert_eq!(hit.triangle, 0);
        assert_eq!(hit.point, p);
        assert!((hit.distance - p.coords.norm()).abs() < 1e-6);
    }

    #[test]
    fn non_finite_queries_do_not_panic() {
        let mesh = face_grid(3, 3);
        let bvh = MeshBvh::build(&mesh);
        for q in [Point3::new(f32::NAN, 0.0, 0.0), Point3::new(0.0, f32::INFINITY, 0.0)] {
            let hit = bvh.closest(&mesh, q);
            assert_eq!(hit.distance, f32::INFINITY);
            assert!(bvh.closest_within(&mesh, q, 10.0).is_none());
        }
        assert!(bvh.closest_within(&mesh, Point3::origin(), f32::NAN).is_none());
        assert!(bvh.closest_within(&mesh, Point3::new(0.5, 0.5, 0.0), -1.0).is_none());
        assert!(bvh.closest_within(&mesh, Point3::new(0.5, 0.5, 0.0), 0.0).is_some());
    }

    #[test]
    fn flat_grid_matches_brute_force() {
        let mesh = face_grid(17, 9);
        let mut rng = Lcg::new(1);
        let queries: Vec<Point3> = (0..500).map(|_| rng.point_in_cube(1.5)).collect();
        check_against_brute_force(&mesh, &queries);
        // Queries on the vertices and on the plane exercise exact ties.
        check_against_brute_force(&mesh, mesh.positions());
    }

    #[test]
    fn icosphere_matches_brute_force() {
        let mesh = icosphere(3);
        let mut rng = Lcg::new(2);
        let mut queries: Vec<Point3> = (0..500).map(|_| rng.point_in_cube(2.0)).collect();
        // Near-surface queries, as the stick stage issues.
        queries.extend(
            mesh.positions().iter().step_by(11).map(|p| p * (1.0 + 0.01 * rng.range(-1.0, 1.0))),
        );
        queries.push(Point3::origin());
        check_against_brute_force(&mesh, &queries);
    }

    #[test]
    fn soup_with_degenerate_triangles_matches_brute_force() {
        for seed in 0..3 {
            let mesh = random_soup(600, seed);
            assert!(mesh.n_degenerate_triangles() > 0);
            let mut rng = Lcg::new(100 + seed);
            let queries: Vec<Point3> = (0..300).map(|_| rng.point_in_cube(1.6)).collect();
            check_against_brute_force(&mesh, &queries);
        }
    }

    #[test]
    fn closest_within_agrees_with_closest() {
        let mesh = icosphere(2);
        let bvh = MeshBvh::build(&mesh);
        let mut rng = Lcg::new(3);
        for _ in 0..300 {
            let q = rng.point_in_cube(2.0);
            let hit = bvh.closest(&mesh, q);
            let radius = rng.range(0.0, 1.5);
            match bvh.closest_within(&mesh, q, radius) {
                Some(within) => {
                    assert!(hit.distance <= radius);
                    assert_eq!(within, hit);
                }
                None => assert!(hit.distance > radius),
            }
        }
    }

    #[test]
    fn a_search_started_from_a_known_surface_point_finds_the_closest() {
        let mesh = icosphere(3);
        let bvh = MeshBvh::build(&mesh);
        let mut rng = Lcg::new(5);
        let queries: Vec<Point3> = (0..400).map(|_| rng.point_in_cube(2.0)).collect();
        // Hints: surface points near (a slightly moved query's answer) and far away.
        let near: Vec<Point3> = queries
            .iter()
            .map(|q| bvh.closest(&mesh, q + Vector3::new(0.02, -0.01, 0.01)).point)
            .collect();
        let far = vec![mesh.positions()[0]; queries.len()];
        let plain = bvh.closest_points(&mesh, &queries);
        for hints in [&near, &far] {
            let started = bvh.closest_points_near(&mesh, &queries, hints);
            for (a, b) in started.iter().zip(&plain) {
                assert!((a.distance - b.distance).abs() <= 1e-6, "{a:?} vs {b:?}");
            }
        }
    }

    #[test]
    fn a_filtered_search_only_answers_with_accepted_triangles() {
        let mesh = icosphere(2);
        let bvh = MeshBvh::build(&mesh);
        let mut rng = Lcg::new(6);
        let queries: Vec<Point3> = (0..200).map(|_| rng.point_in_cube(1.5)).collect();
        let even = |_: usize, t: u32| t.is_multiple_of(2);
        let filtered = bvh.closest_points_where(&mesh, &queries, f32::INFINITY, even);
        for (q, hit) in queries.iter().zip(&filtered) {
            let hit = hit.expect("some even triangle is at a finite distance");
            assert!(hit.triangle.is_multiple_of(2));
            // Brute force over the even triangles.
            let best = (0..mesh.n_triangles())
                .filter(|t| t.is_multiple_of(2))
                .map(|t| {
                    let [a, b, c] = mesh.triangle_points(t);
                    (q - crate::geometry::closest::closest_point_on_triangle(*q, a, b, c).0).norm()
                })
                .fold(f32::INFINITY, f32::min);
            assert!((hit.distance - best).abs() <= 1e-6, "{} vs {best}", hit.distance);
        }
        let none = bvh.closest_points_where(&mesh, &queries, 0.01, |_, _| true);
        assert!(
            none.iter()
                .zip(&queries)
                .all(|(h, q)| h.is_some() == (bvh.closest(&mesh, *q).distance <= 0.01))
        );
    }

    #[test]
    fn batch_is_order_preserving_and_thread_independent() {
        let mesh = random_soup(2000, 9);
        let bvh = MeshBvh::build(&mesh);
        let mut rng = Lcg::new(4);
        let queries: Vec<Point3> = (0..3000).map(|_| rng.point_in_cube(1.5)).collect();
        let parallel = bvh.closest_points(&mesh, &queries);
        let single = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("pool")
            .install(|| bvh.closest_points(&mesh, &queries));
        let serial: Vec<SurfacePoint> = queries.iter().map(|&q| bvh.closest(&mesh, q)).collect();
        assert_eq!(parallel, single);
        assert_eq!(parallel, serial);
    }

    #[test]
    fn timing_smoke() {
        // A small timing print; the full measurements are in the crate's report and are
        // taken in release builds (`cargo test --release --lib bvh -- --nocapture`).
        let mesh = icosphere(4);
        let start = std::time::Instant::now();
        let bvh = MeshBvh::build(&mesh);
        let built = start.elapsed();
        let mut rng = Lcg::new(5);
        let queries: Vec<Point3> =
            mesh.positions().iter().map(|p| p * (1.0 + 0.05 * rng.range(-1.0, 1.0))).collect();
        let start = std::time::Instant::now();
        let hits = bvh.closest_points(&mesh, &queries);
        let queried = start.elapsed();
        assert_eq!(hits.len(), queries.len());
        println!(
            "bvh: {} triangles built in {built:?} (depth {}), {} queries in {queried:?}",
            mesh.n_triangles(),
            bvh.depth(),
            queries.len()
        );
    }
}
