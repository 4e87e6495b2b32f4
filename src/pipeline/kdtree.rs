//! An exact 3-D KD-tree for the Chamfer term's clouds (a car's lidar points, a model's
//! points: hundreds to a few thousand), answering the two queries the refinement makes:
//! the nearest point, started from a known candidate, and the `K` nearest within a bound.
//!
//! Why not kiddo here: most queries come from model points on the car's unseen side, a
//! metre or more from every lidar point; there a split plane prunes almost nothing, while
//! the distance to each node's bounding box does. With box pruning, leaves scanned
//! coordinate by coordinate, and the nearest-point query started from the point's
//! previous winner, the same refinement (identical neighbours, poses and losses) runs
//! faster (docs/benchmarks.md, the Chamfer kernel). Each node holds four children's
//! boxes, tested at once and visited nearest first. kiddo stays for the lidar odometry's
//! large scans.

/// Points per leaf at most, at most 32: a leaf's distances are compared into a `u32`
/// mask (24 took the fewest instructions on the perf workload, with 4 children a node).
const LEAF: usize = 24;
const _: () = assert!(LEAF <= 32);

/// A leaf is scanned this many slots at a time (four `f64`: one AVX2 register).
const LANES: usize = 4;
const _: () = assert!(LEAF.is_multiple_of(LANES));

/// Children per node: a node holds its children's boxes axis by axis, so that the
/// query's distance to all of them is one vector computation (a binary tree tests two
/// boxes per node and visits many more nodes per leaf scanned).
const FAN: usize = 4;
// Node::order's sorting network is written for four.
const _: () = assert!(FAN == 4);

/// A node: up to [`FAN`] children with their points' bounding boxes; every leaf is at the
/// same depth, so a node's children are all leaves or all nodes.
#[derive(Debug, Clone, Copy)]
struct Node {
    /// Per axis, the children's lower and upper bounds (unused slots: infinite).
    lo: [[f64; FAN]; 3],
    hi: [[f64; FAN]; 3],
    /// The children (leaves' indices where `leaves`, else nodes'), the first `len` of
    /// them used.
    child: [u32; FAN],
    len: u32,
    /// Whether the children are leaves. Tested once a node: tested per child (nodes and
    /// leaves in one index space, a bit marking leaves), it was mispredicted about twice
    /// a query.
    leaves: bool,
}

impl Node {
    /// Squared distance from `q` to each child's box (0 inside).
    #[inline]
    fn box_d2(&self, q: &[f64; 3]) -> [f64; FAN] {
        let mut d = [0.0; FAN];
        for (axis, &x) in q.iter().enumerate() {
            for ((d, &lo), &hi) in d.iter_mut().zip(&self.lo[axis]).zip(&self.hi[axis]) {
                let (below, above) = (lo - x, x - hi);
                let e = if below > above { below } else { above };
                let e = if e > 0.0 { e } else { 0.0 };
                *d += e * e;
            }
        }
        d
    }

    /// The children's slots ordered by their box distances `d`, nearest first (a sorting
    /// network of selects, the distances by `min` and `max`: which child is nearest is as
    /// good as random, so a branch would be mispredicted often).
    #[inline]
    fn order(d: &[f64; FAN]) -> [usize; FAN] {
        let (mut v, mut o) = (*d, [0usize, 1, 2, 3]);
        for (a, b) in [(0, 1), (2, 3), (0, 2), (1, 3), (1, 2)] {
            let swap = v[b] < v[a];
            (v[a], v[b]) = (v[a].min(v[b]), v[a].max(v[b]));
            let (x, y) = (o[a], o[b]);
            o[a] = if swap { y } else { x };
            o[b] = if swap { x } else { y };
        }
        o
    }
}

/// A KD-tree over a point cloud: points reordered by leaf, stored coordinate by
/// coordinate, each with its index in the original cloud.
#[derive(Debug, Clone)]
pub struct KdTree {
    leaves: Vec<Leaf>,
    /// Points in the tree.
    len: usize,
    /// The root is node 0 (a cloud of at most [`LEAF`] points: one node, one leaf).
    nodes: Vec<Node>,
}

/// A leaf's points, coordinate by coordinate, with their indices in the cloud; the slots
/// beyond its points are NaN (never nearer than anything), so that a leaf is scanned by a
/// loop of fixed length, without a mispredicted exit.
#[derive(Debug, Clone)]
struct Leaf {
    x: [f64; LEAF],
    y: [f64; LEAF],
    z: [f64; LEAF],
    idx: [u32; LEAF],
}

impl KdTree {
    /// Builds the tree (median splits along each part's widest axis, two levels a node, or
    /// one at the top, until every part fits a leaf); `None` for an empty cloud or one of
    /// more than `u32::MAX` points.
    pub fn new(points: &[[f64; 3]]) -> Option<Self> {
        if points.is_empty() || u32::try_from(points.len()).is_err() {
            return None;
        }
        let mut items: Vec<([f64; 3], u32)> =
            points.iter().zip(0u32..).map(|(p, i)| (*p, i)).collect();
        let mut tree = Self {
            leaves: Vec::with_capacity(points.len() / (LEAF / 2) + 1),
            len: points.len(),
            nodes: Vec::with_capacity(points.len() / LEAF + 1),
        };
        tree.node(&mut items, splits(points.len()));
        Some(tree)
    }

    /// Adds the node of `items` (the whole cloud, or a part of it) and its subtree, which
    /// makes `levels` more median splits; returns its index.
    fn node(&mut self, items: &mut [([f64; 3], u32)], levels: u32) -> u32 {
        let me = self.nodes.len();
        // Unused slots' boxes are infinitely far: they sort last.
        self.nodes.push(Node {
            lo: [[f64::INFINITY; FAN]; 3],
            hi: [[f64::INFINITY; FAN]; 3],
            child: [0; FAN],
            len: 0,
            leaves: levels <= 2,
        });
        // Two median splits, up to four parts, each a leaf or a node of its own; one split
        // where an odd number of them is left, so that the nodes below have four children
        // each (splitting two by two from the top, a cloud of 700 points had nodes of two
        // leaves at the bottom, and a query visited more of them); none for a cloud that
        // fits a leaf.
        let here = levels.min(2 - levels % 2);
        let mut parts: Vec<&mut [([f64; 3], u32)]> = vec![items];
        for _ in 0..here {
            parts = parts.into_iter().flat_map(halve).collect();
        }
        let below = levels - here;
        for (slot, part) in parts.into_iter().filter(|p| !p.is_empty()).enumerate() {
            let (lo, hi) = bounds(part);
            let child = if below == 0 {
                self.leaf_of(part)
            } else {
                self.node(part, below)
            };
            let n = &mut self.nodes[me];
            for k in 0..3 {
                n.lo[k][slot] = lo[k];
                n.hi[k][slot] = hi[k];
            }
            n.child[slot] = child;
            n.len = slot as u32 + 1;
        }
        me as u32
    }

    /// Adds a leaf of `items` (at most [`LEAF`]); returns its index.
    fn leaf_of(&mut self, items: &[([f64; 3], u32)]) -> u32 {
        let mut leaf = Leaf {
            x: [f64::NAN; LEAF],
            y: [f64::NAN; LEAF],
            z: [f64::NAN; LEAF],
            idx: [u32::MAX; LEAF],
        };
        for (k, (p, i)) in items.iter().enumerate() {
            (leaf.x[k], leaf.y[k], leaf.z[k], leaf.idx[k]) = (p[0], p[1], p[2], *i);
        }
        // Fewer leaves than points, and those at most u32::MAX: the index fits.
        let r = self.leaves.len() as u32;
        self.leaves.push(leaf);
        r
    }

    /// Points in the tree.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether it has none (never: [`KdTree::new`] refuses an empty cloud).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The nearest point to `q`: its index and squared distance.
    pub fn nearest_one(&self, q: &[f64; 3]) -> (u32, f64) {
        self.nearest_one_from(q, (f64::INFINITY, 0))
    }

    /// The nearest point to `q`, given a candidate `(squared distance, index)` — any
    /// point of the cloud, ideally a near one — whose distance bounds the search. On a tie
    /// with the candidate the candidate is returned.
    #[inline]
    pub fn nearest_one_from(&self, q: &[f64; 3], start: (f64, u32)) -> (u32, f64) {
        let mut best = start;
        self.one_in(0, q, &mut best);
        (best.1, best.0)
    }

    /// The children of node `n` nearer than `best`, nearest box first, into it.
    fn one_in(&self, n: usize, q: &[f64; 3], best: &mut (f64, u32)) {
        let node = &self.nodes[n];
        let d = node.box_d2(q);
        let order = Node::order(&d);
        if !node.leaves {
            for slot in order {
                // Nearest first: once one box is beyond the best, so are the rest (a NaN
                // query is nowhere nearer: it visits every box and finds nothing).
                if d[slot] >= best.0 {
                    break;
                }
                if (slot as u32) < node.len {
                    self.one_in(node.child[slot] as usize, q, best);
                }
            }
            return;
        }
        for slot in order {
            if d[slot] >= best.0 {
                break;
            }
            if slot as u32 >= node.len {
                continue;
            }
            let c = node.child[slot];
            let mut d2 = [0.0; LEAF];
            // Most leaves hold nothing nearer: one vector compare, no branch per point.
            let b0 = best.0;
            let (idx, mut m) = self.leaf(c, q, &mut d2, |d| d < b0);
            while m != 0 {
                let k = m.trailing_zeros() as usize;
                m &= m - 1;
                if d2[k] < best.0 {
                    *best = (d2[k], idx[k]);
                }
            }
        }
    }

    /// The `K` nearest points to `q` among those within squared distance `bound2`
    /// (inclusive), in no order, with the nearest, the runner-up and the farthest (fewer
    /// than `K` only where fewer lie within the bound).
    #[inline]
    pub fn nearest_n<const K: usize>(&self, q: &[f64; 3], bound2: f64) -> Nearest<K> {
        let mut best = Best::new(bound2);
        self.n_in::<K>(0, q, &mut best);
        best.found()
    }

    /// The children of node `n` within the radius of `best`, nearest box first, into it.
    fn n_in<const K: usize>(&self, n: usize, q: &[f64; 3], best: &mut Best<K>) {
        let node = &self.nodes[n];
        let d = node.box_d2(q);
        let order = Node::order(&d);
        if !node.leaves {
            for slot in order {
                // Nearest first: once one box is beyond the radius, so are the rest.
                if d[slot] > best.r2 {
                    break;
                }
                if (slot as u32) < node.len {
                    self.n_in::<K>(node.child[slot] as usize, q, best);
                }
            }
            return;
        }
        for slot in order {
            if d[slot] > best.r2 {
                break;
            }
            if slot as u32 >= node.len {
                continue;
            }
            let c = node.child[slot];
            let mut d2 = [0.0; LEAF];
            let r0 = best.r2;
            let (idx, mut m) = self.leaf(c, q, &mut d2, |d| d <= r0);
            while m != 0 {
                let k = m.trailing_zeros() as usize;
                m &= m - 1;
                best.insert(d2[k], idx[k]);
            }
        }
    }

    /// Leaf `c`'s squared distances from `q` into `out`, computed
    /// coordinate by coordinate, NaN in its unused slots; returns its slots' point indices
    /// and the mask of the slots where `keep(distance)` (never an unused slot's, where
    /// `keep` compares). The mask is taken four slots at a time from the distances just
    /// computed: taken from `out` afterwards, it was compiled to loads straddling the
    /// stores of the distances, which the CPU cannot forward.
    #[inline]
    fn leaf(
        &self,
        c: u32,
        q: &[f64; 3],
        out: &mut [f64; LEAF],
        keep: impl Fn(f64) -> bool,
    ) -> (&[u32; LEAF], u32) {
        let l = &self.leaves[c as usize];
        let mut m = 0u32;
        for (k, o) in out.chunks_exact_mut(LANES).enumerate() {
            let mut d = [0.0; LANES];
            for (j, d) in d.iter_mut().enumerate() {
                let s = k * LANES + j;
                let (dx, dy, dz) = (l.x[s] - q[0], l.y[s] - q[1], l.z[s] - q[2]);
                *d = dx * dx + dy * dy + dz * dz;
            }
            o.copy_from_slice(&d);
            for (j, &d) in d.iter().enumerate() {
                m |= u32::from(keep(d)) << (k * LANES + j);
            }
        }
        (&l.idx, m)
    }
}

/// The `K` nearest points found so far, in no order (unfilled slots infinitely far), the
/// slot of the farthest, and the squared search radius: the bound, or the farthest kept
/// once there are `K`.
struct Best<const K: usize> {
    d2: [f64; K],
    idx: [u32; K],
    /// Slots filled so far (at most `K`).
    len: usize,
    worst: usize,
    r2: f64,
}

impl<const K: usize> Best<K> {
    /// Nothing found yet, within squared distance `bound2`.
    fn new(bound2: f64) -> Self {
        Self {
            d2: [f64::INFINITY; K],
            idx: [0; K],
            len: 0,
            worst: 0,
            r2: bound2,
        }
    }

    /// Keeps point `i` at squared distance `d` in place of the farthest kept if it is
    /// within the radius and nearer. The farthest is then found again by selects, not
    /// branches (which slot it is is as good as random); kept sorted instead, each
    /// insertion moved the farther points up, 50 instructions against 20. While the slots
    /// fill, a point within the radius takes the next one, and the farthest is found once
    /// they are full (searching the farthest after each insertion while they fill was
    /// slower: a 6-nearest query inserts only about twice K points).
    #[inline]
    fn insert(&mut self, d: f64, i: u32) {
        if self.len < K {
            // Filling: the farthest is found once, when the slots are full.
            if d > self.r2 {
                return;
            }
            (self.d2[self.len], self.idx[self.len]) = (d, i);
            self.len += 1;
            if self.len < K {
                return;
            }
        } else {
            if d > self.r2 || d >= self.d2[self.worst] {
                return;
            }
            self.d2[self.worst] = d;
            self.idx[self.worst] = i;
        }
        let (mut worst, mut far) = (0, self.d2[0]);
        for (j, &x) in self.d2.iter().enumerate().skip(1) {
            let farther = x > far;
            far = if farther { x } else { far };
            worst = if farther { j } else { worst };
        }
        self.worst = worst;
        self.r2 = self.r2.min(far);
    }

    /// The points found, the nearest and the runner-up picked by selects in one pass
    /// (which slot holds them is as good as random; the first of equals wins). The list
    /// needs no order, so it is not sorted (a network of selects would cost instructions
    /// for nothing).
    fn found(&self) -> Nearest<K> {
        let (mut first, mut second) = ((f64::INFINITY, self.idx[0]), f64::INFINITY);
        // Unfilled slots are infinitely far: never the nearest, nor a finite runner-up.
        for (&d, &i) in self.d2.iter().zip(&self.idx) {
            let nearer = d < first.0;
            second = second.min(first.0.max(d));
            first.1 = if nearer { i } else { first.1 };
            first.0 = first.0.min(d);
        }
        Nearest {
            idx: self.idx,
            len: self.len,
            first,
            second,
            // Once the slots are full the farthest is known (Best::insert).
            farthest: if self.len == K {
                self.d2[self.worst]
            } else {
                f64::INFINITY
            },
        }
    }
}

/// What [`KdTree::nearest_n`] found: up to `K` points in no order, the nearest of them
/// and the runner-up's and the farthest's squared distances.
#[derive(Debug, Clone, Copy)]
pub struct Nearest<const K: usize> {
    /// The points' indices, the first `len` of them found.
    pub idx: [u32; K],
    /// Points found.
    pub len: usize,
    /// The nearest, as `(squared distance, index)` (where none was found, an infinite
    /// distance with the first slot's index).
    pub first: (f64, u32),
    /// The runner-up's squared distance (infinite where fewer than two were found).
    pub second: f64,
    /// The farthest's squared distance where `K` were found, else infinite.
    pub farthest: f64,
}

/// The bounding box of `items` (not empty).
fn bounds(items: &[([f64; 3], u32)]) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for (p, _) in items {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    (lo, hi)
}

/// How many median splits, each halving, `n` points need until every part fits a leaf.
fn splits(n: usize) -> u32 {
    let mut h = 0;
    while n.div_ceil(1 << h) > LEAF {
        h += 1;
    }
    h
}

/// `items` split at the median of their widest axis (a set of at most [`LEAF`] points,
/// or of one point, stays whole: the second half is empty).
fn halve(items: &mut [([f64; 3], u32)]) -> [&mut [([f64; 3], u32)]; 2] {
    if items.len() <= LEAF {
        let (a, b) = items.split_at_mut(items.len());
        return [a, b];
    }
    let (lo, hi) = bounds(items);
    let axis = (0..3)
        .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
        .unwrap_or(0);
    let mid = items.len() / 2;
    items.select_nth_unstable_by(mid, |a, b| a.0[axis].total_cmp(&b.0[axis]));
    let (a, b) = items.split_at_mut(mid);
    [a, b]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic cloud: a flattened box of points, some duplicated.
    fn cloud(n: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut s = seed;
        let mut r = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 4.0 - 2.0
        };
        let mut pts: Vec<[f64; 3]> = (0..n).map(|_| [r(), r() * 0.4, r() * 0.3]).collect();
        for k in (0..n).step_by(17) {
            pts[(k * 7) % n] = pts[k];
        }
        pts
    }

    fn d2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
        (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
    }

    /// Every point's squared distance to `q`, sorted.
    fn sorted(pts: &[[f64; 3]], q: &[f64; 3]) -> Vec<f64> {
        let mut d: Vec<f64> = pts.iter().map(|p| d2(p, q)).collect();
        d.sort_by(f64::total_cmp);
        d
    }

    #[test]
    fn queries_match_brute_force_near_and_far() {
        for (n, seed) in [
            (1, 1),
            (7, 2),
            (25, 6),
            (33, 3),
            (49, 7),
            (700, 4),
            (1500, 5),
            (5000, 8),
        ] {
            let pts = cloud(n, seed);
            let tree = KdTree::new(&pts).unwrap();
            assert_eq!(tree.len(), n);
            let queries = cloud(300, seed + 100);
            for (j, q0) in queries.iter().enumerate() {
                // Some queries far outside the cloud, as the unseen side's model points are.
                let s = if j % 3 == 0 { 3.0 } else { 1.0 };
                let q = [q0[0] * s, q0[1] * s, q0[2] * s];
                let d = sorted(&pts, &q);
                let (i, e) = tree.nearest_one(&q);
                assert_eq!(e, d[0]);
                assert_eq!(d2(&pts[i as usize], &q), e);
                // Started from any candidate, the answer is the same distance.
                let c = (j % n) as u32;
                let (i2, e2) = tree.nearest_one_from(&q, (d2(&pts[c as usize], &q), c));
                assert_eq!(e2, d[0]);
                assert_eq!(d2(&pts[i2 as usize], &q), e2);
                let found = tree.nearest_n::<8>(&q, f64::INFINITY);
                let len = found.len;
                assert_eq!(len, n.min(8));
                let mut got: Vec<f64> = found.idx[..len]
                    .iter()
                    .map(|&i| d2(&pts[i as usize], &q))
                    .collect();
                got.sort_by(f64::total_cmp);
                assert_eq!(got, d[..len], "n {n}, query {j}");
                assert_eq!(found.first.0, d[0]);
                assert_eq!(d2(&pts[found.first.1 as usize], &q), d[0]);
                assert_eq!(found.second, if n > 1 { d[1] } else { f64::INFINITY });
                assert_eq!(found.farthest, if n >= 8 { d[7] } else { f64::INFINITY });
            }
        }
    }

    #[test]
    fn nearest_n_keeps_within_the_bound() {
        let pts = cloud(500, 9);
        let tree = KdTree::new(&pts).unwrap();
        for q in cloud(100, 10) {
            let d = sorted(&pts, &q);
            // A bound at the 8th distance (inclusive) still gives all 8…
            let all = tree.nearest_n::<8>(&q, d[7]);
            assert_eq!((all.len, all.farthest), (8, d[7]));
            // …one between the 3rd and 4th gives 3, and one below the nearest none.
            let b = (d[2] + d[3]) / 2.0;
            if d[2] < b && b < d[3] {
                let three = tree.nearest_n::<8>(&q, b);
                assert_eq!((three.len, three.first.0, three.second), (3, d[0], d[1]));
                assert_eq!(three.farthest, f64::INFINITY);
            }
            let none = tree.nearest_n::<8>(&q, d[0] / 2.0);
            assert_eq!((none.len, none.first.0), (0, f64::INFINITY));
        }
    }

    #[test]
    fn nodes_below_the_root_have_four_children() {
        for n in [100, 200, 700, 1500] {
            let tree = KdTree::new(&cloud(n, 11)).unwrap();
            assert!(tree.nodes[1..].iter().all(|node| node.len == 4), "n {n}");
            let leaves = tree.leaves.len();
            assert_eq!(leaves, 1 << splits(n), "n {n}");
        }
        // 700 points: one split at the root, then two a node down to leaves of 21–22.
        assert_eq!(KdTree::new(&cloud(700, 11)).unwrap().nodes[0].len, 2);
    }

    /// The depths of the leaves below node `n` (at `depth`), and their points' indices.
    fn walk(tree: &KdTree, n: usize, depth: usize, depths: &mut Vec<usize>, seen: &mut Vec<u32>) {
        let node = &tree.nodes[n];
        for &c in &node.child[..node.len as usize] {
            if node.leaves {
                depths.push(depth + 1);
                let l = &tree.leaves[c as usize];
                seen.extend(l.idx.iter().copied().filter(|&i| i != u32::MAX));
            } else {
                walk(tree, c as usize, depth + 1, depths, seen);
            }
        }
    }

    #[test]
    fn every_point_is_in_one_leaf_and_every_leaf_at_one_depth() {
        for n in (1..=400).chain([777, 1500, 2049]) {
            let tree = KdTree::new(&cloud(n, 12)).unwrap();
            let (mut depths, mut seen) = (Vec::new(), Vec::new());
            walk(&tree, 0, 0, &mut depths, &mut seen);
            seen.sort_unstable();
            assert_eq!(seen, (0..n as u32).collect::<Vec<_>>(), "n {n}");
            assert!(depths.windows(2).all(|w| w[0] == w[1]), "n {n}: {depths:?}");
        }
    }

    #[test]
    fn empty_clouds_are_refused() {
        assert!(KdTree::new(&[]).is_none());
    }
}
