//! An exact 3-D KD-tree for the Chamfer term's clouds (a car's lidar points, a model's
//! points: hundreds to a few thousand), answering the two queries the refinement makes:
//! the nearest point, started from a known candidate, and the `K` nearest within a bound.
//!
//! Why not kiddo here: on the perf workload kiddo's queries took 58 % of the refinement's
//! time (a sampling profile: 8-nearest lists ≈ 630 ns, nearest ≈ 220 ns), which alone
//! is as much as the whole 100× budget. Most queries come from model points on the car's
//! unseen side, a metre or more from every lidar point; there a split plane prunes almost
//! nothing, while the distance to each node's bounding box does. With box pruning, leaves
//! scanned coordinate by coordinate, and the nearest-point query started from the point's
//! previous winner, the same refinement (identical neighbours, poses and losses) runs
//! ≈ 30 % faster (README, "Measured on the shared KITTI data", the Chamfer kernel). kiddo
//! stays for the lidar odometry's large scans.

/// Points per leaf at most (16–48 measured alike), at most 32: a leaf's distances are
/// compared into a `u32` mask.
const LEAF: usize = 24;
const _: () = assert!(LEAF <= 32);

/// A node: a split (axis, value, two children) or a leaf (a range of the points), and
/// the bounding box of its points either way.
#[derive(Debug, Clone, Copy)]
struct Node {
    /// Split axis 0–2, or [`Node::NO_AXIS`] for a leaf.
    axis: u32,
    split: f64,
    lo: [f64; 3],
    hi: [f64; 3],
    /// Children (a split), or the leaf's index in `leaves` (and `b` unused: while the tree
    /// is built, a leaf's range `a..b` of the sorted points).
    a: u32,
    b: u32,
}

impl Node {
    /// The `axis` of a leaf (it splits nothing).
    const NO_AXIS: u32 = 3;

    /// Squared distance from `q` to the node's box (0 inside).
    #[inline]
    fn box_d2(&self, q: &[f64; 3]) -> f64 {
        let mut d = 0.0;
        for ((lo, hi), x) in self.lo.iter().zip(&self.hi).zip(q) {
            let (below, above) = (lo - x, x - hi);
            let e = if below > above { below } else { above };
            let e = if e > 0.0 { e } else { 0.0 };
            d += e * e;
        }
        d
    }
}

/// A KD-tree over a point cloud: points reordered by leaf, stored coordinate by
/// coordinate, each with its index in the original cloud.
#[derive(Debug, Clone)]
pub struct KdTree {
    leaves: Vec<Leaf>,
    /// Points in the tree.
    len: usize,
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
    /// Builds the tree (median splits along each box's widest axis); `None` for an empty
    /// cloud or one of more than `u32::MAX` points.
    pub fn new(points: &[[f64; 3]]) -> Option<Self> {
        if points.is_empty() || u32::try_from(points.len()).is_err() {
            return None;
        }
        let mut items: Vec<([f64; 3], u32)> =
            points.iter().zip(0u32..).map(|(p, i)| (*p, i)).collect();
        let mut nodes = Vec::with_capacity(2 * points.len() / LEAF + 2);
        build(&mut items, 0, &mut nodes);
        // Each leaf gets LEAF slots, the unused ones NaN (never nearer than anything), so
        // that a leaf is scanned by a loop of fixed length.
        let mut tree = Self {
            leaves: Vec::with_capacity(points.len() / (LEAF / 2) + 1),
            len: points.len(),
            nodes,
        };
        for node in tree.nodes.iter_mut().filter(|n| n.axis == Node::NO_AXIS) {
            let mut leaf = Leaf {
                x: [f64::NAN; LEAF],
                y: [f64::NAN; LEAF],
                z: [f64::NAN; LEAF],
                idx: [u32::MAX; LEAF],
            };
            let range = node.a as usize..node.b as usize;
            for (k, (p, i)) in items[range].iter().enumerate() {
                (leaf.x[k], leaf.y[k], leaf.z[k], leaf.idx[k]) = (p[0], p[1], p[2], *i);
            }
            // Fewer leaves than points: the index fits.
            node.a = tree.leaves.len() as u32;
            tree.leaves.push(leaf);
        }
        Some(tree)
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

    fn one_in(&self, n: usize, q: &[f64; 3], best: &mut (f64, u32)) {
        let node = &self.nodes[n];
        if node.axis == Node::NO_AXIS {
            let mut d2 = [0.0; LEAF];
            let idx = self.leaf(node, q, &mut d2);
            // Most leaves hold nothing nearer: one vector compare, no branch per point.
            let mut m = mask(&d2, |d| d < best.0);
            while m != 0 {
                let k = m.trailing_zeros() as usize;
                m &= m - 1;
                if d2[k] < best.0 {
                    *best = (d2[k], idx[k]);
                }
            }
            return;
        }
        for c in self.children(node, q) {
            if self.nodes[c].box_d2(q) < best.0 {
                self.one_in(c, q, best);
            }
        }
    }

    /// The `K` nearest points to `q` among those within squared distance `bound2`
    /// (inclusive), sorted nearest first as `(squared distance, index)` into `out`;
    /// returns how many (fewer than `K` only where fewer lie within the bound).
    #[inline]
    pub fn nearest_n<const K: usize>(
        &self,
        q: &[f64; 3],
        bound2: f64,
        out: &mut [(f64, u32); K],
    ) -> usize {
        // Empty slots are infinitely far: an insertion needs no count.
        let mut best = Best {
            d2: [f64::INFINITY; K],
            idx: [0; K],
            r2: bound2,
        };
        self.n_in::<K>(0, q, &mut best);
        for (o, (&d, &i)) in out.iter_mut().zip(best.d2.iter().zip(&best.idx)) {
            *o = (d, i);
        }
        // A found point is within a finite distance; an unfilled slot is not.
        best.d2.iter().filter(|d| d.is_finite()).count()
    }

    fn n_in<const K: usize>(&self, n: usize, q: &[f64; 3], best: &mut Best<K>) {
        let node = &self.nodes[n];
        if node.axis == Node::NO_AXIS {
            let mut d2 = [0.0; LEAF];
            let idx = self.leaf(node, q, &mut d2);
            let r0 = best.r2;
            let mut m = mask(&d2, |d| d <= r0);
            while m != 0 {
                let k = m.trailing_zeros() as usize;
                m &= m - 1;
                best.insert(d2[k], idx[k]);
            }
            return;
        }
        for c in self.children(node, q) {
            if self.nodes[c].box_d2(q) <= best.r2 {
                self.n_in::<K>(c, q, best);
            }
        }
    }

    /// A split node's children, the side of `q` first.
    #[inline]
    fn children(&self, node: &Node, q: &[f64; 3]) -> [usize; 2] {
        if q[node.axis as usize] < node.split {
            [node.a as usize, node.b as usize]
        } else {
            [node.b as usize, node.a as usize]
        }
    }

    /// A leaf's squared distances from `q` into `out`, computed coordinate by coordinate,
    /// NaN in its unused slots; returns its slots' point indices.
    #[inline]
    fn leaf(&self, node: &Node, q: &[f64; 3], out: &mut [f64; LEAF]) -> &[u32; LEAF] {
        let l = &self.leaves[node.a as usize];
        for (((o, x), y), z) in out.iter_mut().zip(&l.x).zip(&l.y).zip(&l.z) {
            let (dx, dy, dz) = (x - q[0], y - q[1], z - q[2]);
            *o = dx * dx + dy * dy + dz * dz;
        }
        &l.idx
    }
}

/// The `K` nearest points found so far, sorted, nearest first (unfilled slots infinitely
/// far), and the squared search radius: the bound, or the farthest kept once there are `K`.
struct Best<const K: usize> {
    d2: [f64; K],
    idx: [u32; K],
    r2: f64,
}

impl<const K: usize> Best<K> {
    /// Keeps point `i` at squared distance `d` if it is within the radius and nearer than
    /// the farthest kept, after any at an equal distance. Its place is counted and the
    /// farther ones moved up by selects, not branches: where a point goes is as good as
    /// random, and a loop that stopped there mispredicted about once an insertion.
    #[inline]
    fn insert(&mut self, d: f64, i: u32) {
        if d > self.r2 || d >= self.d2[K - 1] {
            return;
        }
        // Below K: the last slot is farther than d, so pos < K.
        let pos: usize = self.d2.iter().map(|&x| usize::from(x <= d)).sum();
        for j in (1..K).rev() {
            // All ones where slot j takes slot j − 1's point (bit masks: a float select
            // compiled to a branch).
            let up = 0u64.wrapping_sub(u64::from(j > pos));
            let (hi, lo) = (self.d2[j].to_bits(), self.d2[j - 1].to_bits());
            self.d2[j] = f64::from_bits((lo & up) | (hi & !up));
            let up = up as u32;
            self.idx[j] = (self.idx[j - 1] & up) | (self.idx[j] & !up);
        }
        self.d2[pos] = d;
        self.idx[pos] = i;
        self.r2 = self.r2.min(self.d2[K - 1]);
    }
}

/// Bit k set where `keep(d2[k])` (never for a NaN, an unused slot, where `keep` compares).
#[inline]
fn mask(d2: &[f64; LEAF], keep: impl Fn(f64) -> bool) -> u32 {
    let mut m = 0u32;
    for (k, &d) in d2.iter().enumerate() {
        m |= u32::from(keep(d)) << k;
    }
    m
}

/// Builds the subtree of `items` (whose first point is point `offset` of the tree's
/// order) and returns its node's index.
fn build(items: &mut [([f64; 3], u32)], offset: usize, nodes: &mut Vec<Node>) -> u32 {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for (p, _) in items.iter() {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let me = nodes.len();
    // Offsets fit: the tree holds at most u32::MAX points (KdTree::new).
    let range = (offset as u32, (offset + items.len()) as u32);
    nodes.push(Node {
        axis: Node::NO_AXIS,
        split: 0.0,
        lo,
        hi,
        a: range.0,
        b: range.1,
    });
    if items.len() <= LEAF {
        return me as u32;
    }
    let axis = (0..3)
        .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
        .unwrap_or(0);
    let mid = items.len() / 2;
    items.select_nth_unstable_by(mid, |a, b| a.0[axis].total_cmp(&b.0[axis]));
    let split = items[mid].0[axis];
    let (left, right) = items.split_at_mut(mid);
    let a = build(left, offset, nodes);
    let b = build(right, offset + mid, nodes);
    nodes[me].axis = axis as u32;
    nodes[me].split = split;
    nodes[me].a = a;
    nodes[me].b = b;
    me as u32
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
        for (n, seed) in [(1, 1), (7, 2), (33, 3), (700, 4), (1500, 5)] {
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
                let mut out = [(0.0, 0); 8];
                let len = tree.nearest_n::<8>(&q, f64::INFINITY, &mut out);
                assert_eq!(len, n.min(8));
                for (k, &(dk, ik)) in out[..len].iter().enumerate() {
                    assert_eq!(dk, d[k], "n {n}, query {j}, rank {k}");
                    assert_eq!(d2(&pts[ik as usize], &q), dk);
                }
            }
        }
    }

    #[test]
    fn nearest_n_keeps_within_the_bound() {
        let pts = cloud(500, 9);
        let tree = KdTree::new(&pts).unwrap();
        for q in cloud(100, 10) {
            let d = sorted(&pts, &q);
            let mut out = [(0.0, 0); 8];
            // A bound at the 8th distance (inclusive) still gives all 8…
            assert_eq!(tree.nearest_n::<8>(&q, d[7], &mut out), 8);
            assert_eq!(out[7].0, d[7]);
            // …one between the 3rd and 4th gives 3, and one below the nearest none.
            let b = (d[2] + d[3]) / 2.0;
            if d[2] < b && b < d[3] {
                assert_eq!(tree.nearest_n::<8>(&q, b, &mut out), 3);
            }
            assert_eq!(tree.nearest_n::<8>(&q, d[0] / 2.0, &mut out), 0);
        }
    }

    #[test]
    fn empty_clouds_are_refused() {
        assert!(KdTree::new(&[]).is_none());
    }
}
