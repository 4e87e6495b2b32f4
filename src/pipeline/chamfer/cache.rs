//! The nearest-neighbour cache of the Chamfer term: each point's kept neighbours, the proofs
//! that let an evaluation reuse them, and the per-stage workspace.

use super::*;

/// Each point keeps this many nearest neighbours from its last KD-tree query (perf
/// workload, 5 interleaved runs: 6 against 8, 253.0 against 246.0 obs/s on 1 thread and
/// 489.6 against 479.7 on 2, though 870 more queries; 12 or more were slower).
pub const NEIGHBOURS_KEPT: usize = 6;
/// A point that has moved further than this since its previous lookup, and whose kept
/// neighbours no longer hold, asks the tree for its nearest neighbour only (a third of the
/// cost) and keeps none: it is still moving too fast for a list to last, metres.
pub const FAST_MOVE_M: f64 = 0.04;

/// Nearest neighbours without a KD-tree query where that is provably exact. A query from
/// `q0` keeps the [`NEIGHBOURS_KEPT`] nearest points, sorted; every point nearer to `q0`
/// than the farthest of them, at `R`, is among them. At a later `q`, δ = ‖q − q0‖, a scan
/// of the kept points finds the best distance `b`; the nearest neighbour of `q` lies within
/// `b` of `q`, hence within `b + δ` of `q0`, so when `b + δ < R` it is among them and the
/// scan found it (triangle inequality). Otherwise the point queries the tree again. The
/// radius adapts by itself: wide on sparse points, narrow where they are dense. A point
/// that moved more than [`FAST_MOVE_M`] since its previous lookup asks only for the nearest,
/// the search bounded by the distance to its previous winner.
///
/// Each lookup also records a lower bound `s0` on every other point's distance (the
/// runner-up's, or the list bound). Once the point has moved δ from there, every other
/// point is at least `s0 − δ` away, so while the winner's own distance stays below that it
/// is still the nearest: near convergence most lookups are two distance tests. (Testing
/// δ < (s0 − winner's distance) / 2 instead needs no winner distance, but the winner's
/// distance rarely grows by the whole move, so the test with it holds far more lookups.)
/// A new
/// list's query is bounded by the farthest point of an older list (any [`NEIGHBOURS_KEPT`]
/// points of the set bound where its as many nearest lie), which prunes the tree search.
pub(super) struct NnCache {
    /// Per point: its list.
    pub(super) lists: Vec<List>,
    /// Per point: its held winner, and where it looked up last.
    pub(super) held: Vec<Held>,
    /// Lookups answered by a held winner (among `reused`).
    pub(super) holds: usize,
    /// The point whose full list was made last.
    pub(super) last_list: Option<usize>,
    /// The winner of the last nearest-only query.
    pub(super) last_winner: u32,
    pub(super) queries: usize,
    pub(super) reused: usize,
}

/// A point's list of neighbours, in one cache line: where it made its last full query
/// (NaN: never, or a nearest-only query since), the radius `R` of its list, and the
/// [`NEIGHBOURS_KEPT`] nearest points' indices, nearest first (the first `len` used).
/// Their coordinates are read from the searched points: those are a few thousand at
/// most, mostly in the L1 cache, while copies in the lists (32 bytes a neighbour, with
/// its distance) would not fit it.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
pub(super) struct List {
    pub(super) anchor: [f64; 3],
    pub(super) r: f64,
    pub(super) idx: [u32; NEIGHBOURS_KEPT],
    pub(super) len: u8,
}

// One cache line (NEIGHBOURS_KEPT of at most 8).
const _: () = assert!(std::mem::size_of::<List>() == 64);

impl List {
    /// No list.
    const NONE: Self = Self {
        anchor: [f64::NAN; 3],
        r: f64::NAN,
        idx: [0; NEIGHBOURS_KEPT],
        len: 0,
    };

    /// Valid nowhere, though its points still bound a new query.
    pub(super) fn invalidate(&mut self) {
        (self.anchor, self.r) = ([f64::NAN; 3], f64::NAN);
    }
}

/// A point's held winner and where it looked up last, in one cache line (a held lookup
/// reads and writes nothing else of the point, besides the winner's coordinates among the
/// searched points): where the winner was proven nearest, the bound on every other
/// point's distance from there, and the winner's index.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
pub(super) struct Held {
    /// Where the winner was proven nearest (NaN: no hold).
    pub(super) at: [f64; 3],
    /// The bound `s0` on every other point's distance from `at` (NaN: none).
    pub(super) s0: f64,
    /// Where the point looked up last (NaN: never).
    pub(super) last: [f64; 3],
    /// The winner, which is also the point's last winner where it holds nothing (a fast
    /// mover's): it bounds the next query.
    pub(super) idx: u32,
}

const _: () = assert!(std::mem::size_of::<Held>() == 64);

impl Held {
    /// Never looked up (and a last winner of 0, read only after a lookup wrote one).
    const NONE: Self = Self {
        at: [f64::NAN; 3],
        s0: f64::NAN,
        last: [f64::NAN; 3],
        idx: 0,
    };

    /// Winner `idx` found at `q`, holding nothing.
    pub(super) fn unheld(idx: u32, q: [f64; 3]) -> Self {
        Self {
            last: q,
            idx,
            ..Self::NONE
        }
    }
}

thread_local! {
    /// Caches of finished refinements on this thread, for the next: their buffers are
    /// reset rather than allocated and filled anew (allocating and zeroing the neighbour
    /// slots for every observation showed in profiles).
    static SPARE_CACHES: RefCell<Vec<NnCache>> = const { RefCell::new(Vec::new()) };
}

/// Spare caches kept per thread at most (a refinement uses two).
pub(super) const SPARE_CACHES_KEPT: usize = 4;

impl NnCache {
    /// A cache for `n` points: a spare one reset, else a new one.
    pub(super) fn new(n: usize) -> Self {
        let spare = SPARE_CACHES
            .try_with(|s| s.borrow_mut().pop())
            .ok()
            .flatten();
        let mut c = spare.unwrap_or_else(Self::empty);
        c.reset(n);
        c
    }

    /// A cache without buffers.
    pub(super) fn empty() -> Self {
        Self {
            lists: Vec::new(),
            held: Vec::new(),
            holds: 0,
            last_list: None,
            last_winner: 0,
            queries: 0,
            reused: 0,
        }
    }

    /// Forgets every point's lookups, for `n` points. The neighbour slots and held
    /// indices are only resized: a slot is read only below its list's `len`, a held
    /// index only after a lookup wrote it.
    pub(super) fn reset(&mut self, n: usize) {
        self.lists.clear();
        self.lists.resize(n, List::NONE);
        self.held.clear();
        self.held.resize(n, Held::NONE);
        self.holds = 0;
        self.last_list = None;
        self.last_winner = 0;
        self.queries = 0;
        self.reused = 0;
    }

    /// The nearest of `points` (indexed by `tree`) to `q`, for point `i` of this set, and
    /// with `margin` a lower bound on how much farther every other point is (0 where none
    /// is known or none was asked for).
    #[inline(always)]
    pub(super) fn nearest(
        &mut self,
        tree: &KdTree,
        points: &[[f64; 3]],
        i: u32,
        q: [f64; 3],
        reuse: bool,
        margin: bool,
    ) -> (u32, f64) {
        let d2 = |a: &[f64]| dist2(&q, a);
        if reuse {
            // Every other point is at least s0 − δ from q; the winner is at dw. The most
            // frequent answer, so it is tested where the lookup is made, the rest out of line.
            let ix = i as usize;
            let h = &mut self.held[ix];
            let s0 = h.s0;
            let dq = d2(&h.at);
            if dq < s0 * s0 {
                let room = s0 - dq.sqrt();
                let dw = d2(&points[h.idx as usize]);
                if dw < room * room {
                    h.last = q;
                    self.reused += 1;
                    self.holds += 1;
                    let m = if margin { room - dw.sqrt() } else { 0.0 };
                    return (h.idx, m);
                }
            }
        }
        self.nearest_unheld(tree, points, i, q, reuse)
    }

    /// [`Self::nearest`] where the held winner does not hold: the kept list, else a query.
    #[inline(never)]
    pub(super) fn nearest_unheld(
        &mut self,
        tree: &KdTree,
        points: &[[f64; 3]],
        i: u32,
        q: [f64; 3],
        reuse: bool,
    ) -> (u32, f64) {
        let i = i as usize;
        let d2 = |a: &[f64]| dist2(&q, a);
        let list = &self.lists[i];
        let big_r = list.r;
        let moved2 = d2(&list.anchor);
        if reuse && moved2 < big_r * big_r {
            let moved = moved2.sqrt();
            // The nearest and the runner-up of the whole list, by selects rather than
            // branches (which one wins is as good as random; the first of equals does).
            // Scanning every kept point, rather than stopping where the rest cannot win,
            // also bounds the others tighter: more holds and carried correspondences.
            let (mut best_d, mut best, mut second) = (f64::INFINITY, list.idx[0], f64::INFINITY);
            for &k in &list.idx[..usize::from(list.len)] {
                let d = d2(&points[k as usize]);
                let nearer = d < best_d;
                second = second.min(best_d.max(d));
                best_d = best_d.min(d);
                best = if nearer { k } else { best };
            }
            // Points not in the list are at least R − δ from q.
            let unseen = big_r - moved;
            let b = best_d.sqrt();
            if b + moved < big_r {
                self.reused += 1;
                let other = second.sqrt().min(unseen);
                self.hold(i, q, best, b, other);
                return (best, (other - b).max(0.0));
            }
        }
        self.queries += 1;
        let last = self.held[i].last;
        let first = last[0].is_nan();
        let fast = d2(&last) > FAST_MOVE_M * FAST_MOVE_M;
        if !reuse || fast {
            self.lists[i].invalidate();
            // The previous winner bounds the search (often it is still the nearest), or on
            // a first lookup the last one's winner, a neighbour's; no margin is known, so
            // it holds nothing.
            let c = if first {
                self.last_winner
            } else {
                self.held[i].idx
            };
            let (w, _) = tree.nearest_one_from(&q, (d2(&points[c as usize]), c));
            self.held[i] = Held::unheld(w, q);
            self.last_winner = w;
            return (w, 0.0);
        }
        // Any full list bounds the search — this point's earlier one, else the last one
        // made: its points are all within the farthest of them from q, so the
        // NEIGHBOURS_KEPT nearest are too.
        let source = if usize::from(self.lists[i].len) == NEIGHBOURS_KEPT {
            Some(i)
        } else {
            self.last_list
        };
        // (The farthest by a compare the compiler makes a `max`: the list is in no order,
        // and `f64::max` was compiled to a branch, mispredicted once a query.)
        let bound = source.map_or(f64::INFINITY, |j| {
            self.lists[j]
                .idx
                .iter()
                .map(|&c| d2(&points[c as usize]))
                .fold(0.0, |m, d| if d > m { d } else { m })
        });
        let nn = tree.nearest_n::<NEIGHBOURS_KEPT>(&q, bound);
        let list = &mut self.lists[i];
        list.idx = nn.idx;
        list.len = nn.len as u8;
        if nn.len == NEIGHBOURS_KEPT {
            self.last_list = Some(i);
        }
        // A tree with fewer points than that holds them all: the list is valid anywhere
        // (the farthest is then infinite).
        (list.anchor, list.r) = (q, nn.farthest.sqrt());
        let runner_up = nn.second.sqrt();
        // (None found only for a query of NaN, whose distances lie within no bound: the
        // nearest is then infinitely far, at the list's first slot.)
        let (best, winner) = (nn.first.0.sqrt(), nn.first.1);
        self.hold(i, q, winner, best, runner_up);
        (winner, runner_up - best)
    }

    /// Point `i` looked up at `q` and has neighbour `idx` as winner, at distance `b`,
    /// every other point at least `other` away: the winner holds while its distance stays
    /// below `other` less the point's move.
    #[inline]
    pub(super) fn hold(&mut self, i: usize, q: [f64; 3], idx: u32, b: f64, other: f64) {
        self.held[i] = if other > b {
            Held {
                at: q,
                s0: other,
                last: q,
                idx,
            }
        } else {
            Held::unheld(idx, q)
        };
    }
}

/// Squared distance from `q` to the point in the first three entries of `a`.
#[inline(always)]
pub(super) fn dist2(q: &[f64; 3], a: &[f64]) -> f64 {
    (q[0] - a[0]).powi(2) + (q[1] - a[1]).powi(2) + (q[2] - a[2]).powi(2)
}

impl Drop for NnCache {
    /// Gives the buffers to the thread's spares (none once the thread is ending).
    fn drop(&mut self) {
        if self.lists.capacity() == 0 {
            return;
        }
        let _ = SPARE_CACHES.try_with(|s| {
            if let Ok(mut spares) = s.try_borrow_mut()
                && spares.len() < SPARE_CACHES_KEPT
            {
                spares.push(std::mem::replace(self, Self::empty()));
            }
        });
    }
}

/// [`Frozen`]'s buckets: bucket 0 below [`FROZEN_MIN_M`], then quarter octaves.
pub(super) const BUCKETS: usize = 96;
/// A point whose σ is below this (or unknown) is looked up at every evaluation, metres.
pub(super) const FROZEN_MIN_M: f64 = 1.0 / 16_777_216.0;
/// An evaluation that would look up more than this share of a half's points looks up all
/// of them and proves them anew at its pose (the time is flat over a wide range).
pub(super) const FULL_PASS_SHARE: f64 = 0.7;

/// The bucket of σ: 0 below [`FROZEN_MIN_M`] or NaN, else one more than the quarter
/// octaves above it (the float's exponent and top two mantissa bits), at most
/// `BUCKETS − 1`. Bucket b ≥ 1 holds the σ whose quarter octave is b − 1 above
/// [`FROZEN_MIN_M`]'s, so every σ of a bucket above `bucket(β)` exceeds β.
pub(super) fn bucket(sigma: f64) -> usize {
    // NaN compares false: bucket 0.
    if sigma.partial_cmp(&FROZEN_MIN_M).is_none_or(|o| o.is_lt()) {
        return 0;
    }
    let quarter_octave = |v: f64| v.to_bits() >> 50;
    let b = quarter_octave(sigma) - quarter_octave(FROZEN_MIN_M) + 1;
    usize::try_from(b).map_or(BUCKETS - 1, |b| b.min(BUCKETS - 1))
}

/// One half's correspondences, proven all at once at `pose`. Each point's σ is half the
/// margin by which every other candidate was farther than its winner: the winner stays the
/// nearest until the point has moved σ (triangle inequality, both distances changing by at
/// most the move). A pose change (Δt, Δψ) moves no point further than Δt + |Δψ| (arm + Δt),
/// where arm bounds the points' horizontal distance from the object's vertical axis at
/// `pose`; so at a new pose the points of σ above that bound keep their correspondences,
/// and their sums, grouped in buckets of σ, are added without looking at them.
pub(super) struct Frozen {
    /// Where the proof was made (`None`: not yet, or the point set changed).
    pub(super) pose: Option<Pose>,
    pub(super) arm: f64,
    /// `order[start[b]..start[b + 1]]`: the points of bucket b, in the half's order.
    pub(super) start: [u32; BUCKETS + 1],
    pub(super) order: Vec<u32>,
    /// `suffix[b]`: the sums over buckets b and above (`suffix[BUCKETS]` is zero); empty
    /// until the first full pass.
    pub(super) suffix: Vec<Moments>,
    /// Each bucket's sums (scratch for a full pass).
    pub(super) sums: Vec<Moments>,
    /// Per point of the half (by position), its bucket.
    pub(super) of: Vec<u8>,
}

impl Frozen {
    pub(super) fn new() -> Self {
        Self {
            pose: None,
            arm: 0.0,
            start: [0; BUCKETS + 1],
            order: Vec::new(),
            // Allocated by the first full pass: a workspace without reuse (`linearise`,
            // Adam) never makes one.
            suffix: Vec::new(),
            sums: Vec::new(),
            of: Vec::new(),
        }
    }

    /// How far a point may have moved since the proof at `p0`, at most, metres.
    pub(super) fn moved(&self, p0: &Pose, pose: &Pose) -> f64 {
        let dt = (pose.t - p0.t).norm();
        let bound = dt + (pose.yaw - p0.yaw).abs() * (self.arm + dt);
        // Room for rounding in the distances the margins came from.
        bound * (1.0 + 1e-9) + 1e-12
    }
}

/// One half of Eq. (cd): its nearest-neighbour cache and its frozen correspondences.
pub(super) struct Side {
    pub(super) nn: NnCache,
    pub(super) frozen: Frozen,
    /// Correspondences carried over from a proof without looking at the point.
    pub(super) carried: usize,
}

/// How one half looks its points up at a pose.
pub(super) struct HalfQuery<'p> {
    /// The half's points, and the tree and points to search.
    pub(super) ids: &'p [u32],
    pub(super) tree: &'p KdTree,
    pub(super) targets: &'p [[f64; 3]],
    /// Reuse neighbours and proofs from earlier evaluations.
    pub(super) reuse: bool,
    /// Prove correspondences at full passes (the point set and weights do not change with
    /// the pose).
    pub(super) freeze: bool,
    /// The bound on the points' horizontal distance from the object's axis, when known
    /// without looking (the model's); else the largest query's, in the object frame.
    pub(super) arm: Option<f64>,
}

impl Side {
    pub(super) fn new(n: usize) -> Self {
        Self {
            nn: NnCache::new(n),
            frozen: Frozen::new(),
            carried: 0,
        }
    }

    /// Adds the half's correspondences at `pose` into `m`: point `id` queries at
    /// `query(id)`, and `add(m, id, winner)` adds its correspondence.
    pub(super) fn evaluate(
        &mut self,
        h: &HalfQuery,
        pose: &Pose,
        query: impl Fn(u32) -> [f64; 3],
        add: impl Fn(&mut Moments, u32, u32),
        m: &mut Moments,
    ) {
        if !(h.reuse && h.freeze) {
            for &id in h.ids {
                let (w, _) = self
                    .nn
                    .nearest(h.tree, h.targets, id, query(id), h.reuse, false);
                add(m, id, w);
            }
            return;
        }
        let fr = &mut self.frozen;
        if let Some(p0) = fr.pose {
            let b = bucket(fr.moved(&p0, pose));
            let active = fr.start[b + 1] as usize;
            if (active as f64) <= FULL_PASS_SHARE * h.ids.len() as f64 {
                m.merge(&fr.suffix[b + 1]);
                for &id in &fr.order[..active] {
                    let (w, _) = self
                        .nn
                        .nearest(h.tree, h.targets, id, query(id), true, false);
                    add(m, id, w);
                }
                self.carried += h.ids.len() - active;
                return;
            }
        }
        // A full pass: every point looked up, its σ bucketed.
        fr.sums.clear();
        fr.sums.resize(BUCKETS, Moments::ZERO);
        fr.suffix.resize(BUCKETS + 1, Moments::ZERO);
        let mut counts = [0u32; BUCKETS];
        let mut arm2: f64 = 0.0;
        fr.of.clear();
        for &id in h.ids {
            let q = query(id);
            if h.arm.is_none() {
                arm2 = arm2.max(q[0] * q[0] + q[1] * q[1]);
            }
            let (w, margin) = self.nn.nearest(h.tree, h.targets, id, q, true, true);
            let b = bucket(margin / 2.0);
            add(&mut fr.sums[b], id, w);
            counts[b] += 1;
            fr.of.push(b as u8);
        }
        fr.arm = h.arm.unwrap_or(arm2.sqrt());
        fr.start[0] = 0;
        for (b, c) in counts.iter().enumerate() {
            fr.start[b + 1] = fr.start[b] + c;
        }
        let mut next = fr.start;
        fr.order.clear();
        fr.order.resize(h.ids.len(), 0);
        for (&id, &b) in h.ids.iter().zip(&fr.of) {
            let slot = &mut next[usize::from(b)];
            fr.order[*slot as usize] = id;
            *slot += 1;
        }
        fr.suffix[BUCKETS] = Moments::ZERO;
        for b in (0..BUCKETS).rev() {
            let mut s = fr.suffix[b + 1];
            s.merge(&fr.sums[b]);
            fr.suffix[b] = s;
        }
        m.merge(&fr.suffix[0]);
        fr.pose = Some(*pose);
    }
}

/// The points one stage of the refinement uses, their weights, and their caches.
pub(super) struct Workspace {
    pub(super) lidar_idx: Vec<u32>,
    pub(super) model_idx: Vec<u32>,
    pub(super) lidar_weight: f64,
    pub(super) model_weight: f64,
    pub(super) lidar: Side,
    pub(super) model: Side,
    /// Σ w × model block over `model_idx`: with the symmetric term every model point has a
    /// correspondence at every pose, so this part of the model half's sums never changes
    /// (reading each point's block per correspondence missed the data cache).
    /// (Zero for the other terms, whose model points change with the pose.)
    pub(super) model_blocks: Moments,
    pub(super) reuse: bool,
    pub(super) linearisations: usize,
}

impl Workspace {
    /// Every `lidar_stride`-th lidar and `model_stride`-th model point, each standing for
    /// its stride's worth of points in a summed loss.
    pub(super) fn new(p: &ChamferProblem, lidar_stride: usize, model_stride: usize) -> Self {
        let mut ws = Self {
            lidar_idx: Vec::new(),
            model_idx: Vec::new(),
            lidar_weight: 1.0,
            model_weight: 1.0,
            lidar: Side::new(p.lidar.len()),
            model: Side::new(p.shape.points.len()),
            model_blocks: Moments::ZERO,
            reuse: true,
            linearisations: 0,
        };
        ws.set_strides(p, lidar_stride, model_stride);
        ws
    }

    /// From here on every `lidar_stride`-th lidar and `model_stride`-th model point, each
    /// standing for its stride's worth of points in a summed loss; the kept neighbours stay.
    pub(super) fn set_strides(
        &mut self,
        p: &ChamferProblem,
        lidar_stride: usize,
        model_stride: usize,
    ) {
        let pick = |n: usize, stride: usize| -> Vec<u32> {
            (0..n).step_by(stride.max(1)).map(|i| i as u32).collect()
        };
        // Lidar points keep their order (a scan's keeps neighbours together); the model's
        // are in Morton order, so that each new list's query is bounded by a near
        // neighbour's list, and a subsample of them follows the order they were given in.
        self.lidar_idx = pick(p.lidar.len(), lidar_stride);
        self.model_idx = pick(p.shape.points.len(), model_stride);
        if model_stride > 1 {
            for k in &mut self.model_idx {
                *k = p.shape.rank[*k as usize];
            }
        }
        // New points and weights: earlier proofs no longer sum them.
        self.lidar.frozen.pose = None;
        self.model.frozen.pose = None;
        self.lidar_weight = p.lidar.len() as f64 / self.lidar_idx.len().max(1) as f64;
        self.model_weight = p.shape.points.len() as f64 / self.model_idx.len().max(1) as f64;
        self.model_blocks = Moments::ZERO;
        if p.variant == ChamferVariant::Symmetric {
            let w = self.model_half_weight(p.reduction, self.model_idx.len());
            for &k in &self.model_idx {
                // The block alone: no lidar point, so the other sums stay zero.
                self.model_blocks
                    .add(&p.shape.block[k as usize].block(), &[0.0; 4], w);
            }
        }
    }

    /// The weight of each of `n` model points' correspondences in the model → lidar half.
    pub(super) fn model_half_weight(&self, reduction: Reduction, n: usize) -> f64 {
        match reduction {
            Reduction::Mean => 1.0 / n.max(1) as f64,
            Reduction::Sum => self.model_weight,
        }
    }

    /// Whether this workspace uses fewer points than the whole problem.
    pub(super) fn is_coarser(&self, p: &ChamferProblem) -> bool {
        self.lidar_idx.len() < p.lidar.len() || self.model_idx.len() < p.shape.points.len()
    }

    pub(super) fn queries(&self) -> usize {
        self.lidar.nn.queries + self.model.nn.queries
    }

    pub(super) fn reused(&self) -> usize {
        self.lidar.nn.reused + self.model.nn.reused
    }

    pub(super) fn holds(&self) -> usize {
        self.lidar.nn.holds + self.model.nn.holds
    }

    pub(super) fn carried(&self) -> usize {
        self.lidar.carried + self.model.carried
    }
}
