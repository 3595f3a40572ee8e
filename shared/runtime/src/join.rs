//! Joining two inputs by frame sequence (the descriptor: segments with their clean depth).
//!
//! Each sample waits in the join until its partner arrives, in shared memory while its side
//! holds at most `max_shared` samples (below the edge's `borrowed` limit); beyond that the
//! oldest is copied out and its shared-memory sample released. A side takes no more input
//! while `max_ahead` of its samples wait ahead of the newest pair (backpressure: a lossless
//! edge then holds its publisher, so a killed join loses only a few frames), unless the other
//! side holds a newer sample, whose partner must still be in this side's queue. Samples
//! behind the newest pair do not count: those are partners lost upstream (a replica killed
//! with frames in hand) or late ones, and they must not stop the join. (They used to: the
//! lost partners filled a fixed hold, the join stopped taking depth, the publisher upstream
//! blocked on its full queue, and only a timer broke the jam, one lost frame at a time,
//! dropping frames the restarted replica then delivered.) A copy costs ~0.1 ms for a 640x480
//! frame and is made only while more than `max_shared` partners are late at once; in a
//! steady run every sample stays in shared memory.
//!
//! A sample whose partner never comes (lost with a killed process) is dropped once
//! `overtaken` pairs have completed since it arrived, a newer one among them: the graph is
//! flowing past it. A count, not a time: a graph standing still (a hung stage upstream
//! blocking a lossless edge until the watchdog restarts it) drops nothing, however long it
//! stands. How far a real partner can fall behind is bounded by the edges: an upstream
//! replica holding frame `n` stops its lossless publisher after a queue's worth (4) of
//! further frames, so a handful of pairs at most complete past a partner that is still
//! coming. `max_held` bounds each side for the case that one input stops altogether; the
//! oldest is dropped first.

use crate::Received;
use depthflow_contract::{EdgeHeader, FrameHeader};
use iceoryx2::prelude::ZeroCopySend;
use std::collections::BTreeMap;
use std::fmt::Debug;

/// A sample that can leave shared memory: `spill` copies it out and releases the sample.
pub trait Spill: Sized {
    fn is_shared(&self) -> bool;
    fn spill(self) -> Self;
}

/// A sample held by a join: in shared memory, or copied out of it.
pub enum Held<T: Debug + ZeroCopySend + Copy + 'static, H: EdgeHeader> {
    Shared(Received<T, H>),
    Copied {
        header: H,
        payload: Vec<T>,
        received_ns: u64,
    },
}

impl<T: Debug + ZeroCopySend + Copy + 'static, H: EdgeHeader> Held<T, H> {
    pub fn header(&self) -> &H {
        match self {
            Held::Shared(r) => r.header(),
            Held::Copied { header, .. } => header,
        }
    }
    pub fn frame(&self) -> &FrameHeader {
        self.header().frame()
    }
    pub fn payload(&self) -> &[T] {
        match self {
            Held::Shared(r) => r.payload(),
            Held::Copied { payload, .. } => payload,
        }
    }
    pub fn received_ns(&self) -> u64 {
        match self {
            Held::Shared(r) => r.received_ns,
            Held::Copied { received_ns, .. } => *received_ns,
        }
    }
}

impl<T: Debug + ZeroCopySend + Copy + 'static, H: EdgeHeader> From<Received<T, H>> for Held<T, H> {
    fn from(r: Received<T, H>) -> Self {
        Held::Shared(r)
    }
}

impl<T: Debug + ZeroCopySend + Copy + 'static, H: EdgeHeader> Spill for Held<T, H> {
    fn is_shared(&self) -> bool {
        matches!(self, Held::Shared(_))
    }
    fn spill(self) -> Self {
        match self {
            Held::Shared(r) => Held::Copied {
                header: *r.header(),
                payload: r.payload().to_vec(),
                received_ns: r.received_ns,
            },
            copied => copied,
        }
    }
}

/// Limits of a [`Join`].
#[derive(Debug, Clone, Copy)]
pub struct JoinLimits {
    /// Samples per side kept in shared memory; must stay below the edge's `borrowed` limit
    /// (the next receive needs one more).
    pub max_shared: usize,
    /// Samples per side newer than the newest pair after which the side takes no more input
    /// (while the other side holds nothing newer).
    pub max_ahead: usize,
    /// Samples per side in all; beyond it the oldest is dropped.
    pub max_held: usize,
    /// Pairs completed since a sample arrived after which its partner is taken for lost.
    pub overtaken: u64,
}

struct Entry<X> {
    item: X,
    /// Pairs completed before it arrived.
    pairs_before: u64,
}

struct Side<X> {
    held: BTreeMap<u64, Entry<X>>,
}

impl<X: Spill> Side<X> {
    fn new() -> Self {
        Side {
            held: BTreeMap::new(),
        }
    }

    /// Inserts, spills the oldest shared sample beyond `max_shared`, drops the oldest beyond
    /// `max_held`; returns the sequences dropped (a replaced duplicate among them).
    fn push(&mut self, seq: u64, item: X, pairs: u64, limits: &JoinLimits) -> Vec<u64> {
        let mut dropped = Vec::new();
        if self
            .held
            .insert(
                seq,
                Entry {
                    item,
                    pairs_before: pairs,
                },
            )
            .is_some()
        {
            dropped.push(seq);
        }
        let shared = self.held.values().filter(|e| e.item.is_shared()).count();
        if shared > limits.max_shared
            && let Some((&oldest, _)) = self.held.iter().find(|(_, e)| e.item.is_shared())
            && let Some(e) = self.held.remove(&oldest)
        {
            self.held.insert(
                oldest,
                Entry {
                    item: e.item.spill(),
                    pairs_before: e.pairs_before,
                },
            );
        }
        while self.held.len() > limits.max_held.max(1) {
            if let Some((seq, _)) = self.held.pop_first() {
                dropped.push(seq);
            }
        }
        dropped
    }

    /// Samples newer than the newest pair (`done`).
    fn ahead(&self, done: Option<u64>) -> usize {
        match done {
            Some(d) => self.held.range(d.saturating_add(1)..).count(),
            None => self.held.len(),
        }
    }

    fn newest(&self) -> Option<u64> {
        self.held.last_key_value().map(|(&k, _)| k)
    }

    fn expire(&mut self, pairs: u64, done: u64, overtaken: u64) -> Vec<u64> {
        let old: Vec<u64> = self
            .held
            .iter()
            .filter(|(seq, e)| **seq < done && pairs - e.pairs_before >= overtaken)
            .map(|(&seq, _)| seq)
            .collect();
        for seq in &old {
            self.held.remove(seq);
        }
        old
    }
}

/// Pairs samples of two inputs (`A`, `B`) by sequence; see the module documentation.
pub struct Join<A: Spill, B: Spill> {
    a: Side<A>,
    b: Side<B>,
    limits: JoinLimits,
    newest_done: Option<u64>,
    /// Pairs completed so far.
    pairs: u64,
}

impl<A: Spill, B: Spill> Join<A, B> {
    pub fn new(limits: JoinLimits) -> Self {
        Join {
            a: Side::new(),
            b: Side::new(),
            limits,
            newest_done: None,
            pairs: 0,
        }
    }

    /// Whether to take the next sample of the first input.
    pub fn wants_a(&self) -> bool {
        self.a.ahead(self.newest_done) < self.limits.max_ahead || self.b.newest() > self.a.newest()
    }

    /// Whether to take the next sample of the second input.
    pub fn wants_b(&self) -> bool {
        self.b.ahead(self.newest_done) < self.limits.max_ahead || self.a.newest() > self.b.newest()
    }

    /// Holds a sample of the first input; returns the sequences dropped to make room.
    pub fn push_a(&mut self, seq: u64, item: A) -> Vec<u64> {
        self.a.push(seq, item, self.pairs, &self.limits)
    }

    /// Holds a sample of the second input; returns the sequences dropped to make room.
    pub fn push_b(&mut self, seq: u64, item: B) -> Vec<u64> {
        self.b.push(seq, item, self.pairs, &self.limits)
    }

    /// The oldest complete pair, taken out of the join.
    pub fn next_pair(&mut self) -> Option<(u64, A, B)> {
        let seq = self
            .a
            .held
            .keys()
            .find(|k| self.b.held.contains_key(k))
            .copied()?;
        let a = self.a.held.remove(&seq)?;
        let b = self.b.held.remove(&seq)?;
        self.newest_done = Some(self.newest_done.map_or(seq, |d| d.max(seq)));
        self.pairs += 1;
        Some((seq, a.item, b.item))
    }

    /// Drops every sample older than the newest completed pair: on `latest` edges a frame
    /// lost on one input leaves its partner behind for ever, and nothing older is coming.
    pub fn drop_overtaken(&mut self) -> Vec<u64> {
        let Some(done) = self.newest_done else {
            return Vec::new();
        };
        let mut dropped: Vec<u64> = self.a.held.range(..done).map(|(&k, _)| k).collect();
        dropped.extend(self.b.held.range(..done).map(|(&k, _)| k));
        self.a.held.retain(|&k, _| k >= done);
        self.b.held.retain(|&k, _| k >= done);
        dropped
    }

    /// Drops the samples overtaken by `overtaken` pairs, a newer one among them.
    pub fn expire(&mut self) -> Vec<u64> {
        let Some(done) = self.newest_done else {
            return Vec::new();
        };
        let mut dropped = self.a.expire(self.pairs, done, self.limits.overtaken);
        dropped.extend(self.b.expire(self.pairs, done, self.limits.overtaken));
        dropped
    }

    /// Samples held: (first input, second input).
    pub fn held(&self) -> (usize, usize) {
        (self.a.held.len(), self.b.held.len())
    }

    /// Samples held in shared memory: (first input, second input).
    pub fn shared(&self) -> (usize, usize) {
        let count = |it: &mut dyn Iterator<Item = bool>| it.filter(|&s| s).count();
        (
            count(&mut self.a.held.values().map(|e| e.item.is_shared())),
            count(&mut self.b.held.values().map(|e| e.item.is_shared())),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stand-in sample: `shared` until spilled.
    #[derive(Debug, PartialEq)]
    struct S {
        seq: u64,
        shared: bool,
    }
    impl Spill for S {
        fn is_shared(&self) -> bool {
            self.shared
        }
        fn spill(self) -> Self {
            S {
                shared: false,
                ..self
            }
        }
    }
    fn s(seq: u64) -> S {
        S { seq, shared: true }
    }
    const LIMITS: JoinLimits = JoinLimits {
        max_shared: 3,
        max_ahead: 3,
        max_held: 8,
        overtaken: 4,
    };

    #[test]
    fn pairs_in_sequence_order_whatever_the_arrival_order() {
        let mut j: Join<S, S> = Join::new(LIMITS);
        for seq in [2, 0, 1] {
            assert!(j.push_b(seq, s(seq)).is_empty());
        }
        for seq in [1, 2, 0] {
            assert!(j.push_a(seq, s(seq)).is_empty());
        }
        let order: Vec<u64> = std::iter::from_fn(|| j.next_pair().map(|p| p.0)).collect();
        assert_eq!(order, vec![0, 1, 2]);
        assert_eq!(j.held(), (0, 0));
    }

    /// The two inputs' queues, taken from only while the join wants them.
    struct Queues {
        a: std::collections::VecDeque<u64>,
        b: std::collections::VecDeque<u64>,
    }

    impl Queues {
        /// Takes what the join wants, pairs, expires; returns (paired, expired).
        fn step(&mut self, j: &mut Join<S, S>) -> (Vec<u64>, Vec<u64>) {
            let (mut paired, mut expired) = (vec![], vec![]);
            loop {
                let mut moved = false;
                if j.wants_a()
                    && let Some(k) = self.a.pop_front()
                {
                    assert!(j.push_a(k, s(k)).is_empty());
                    moved = true;
                }
                if j.wants_b()
                    && let Some(k) = self.b.pop_front()
                {
                    assert!(j.push_b(k, s(k)).is_empty());
                    moved = true;
                }
                assert!(j.shared().0 <= 3 && j.shared().1 <= 3);
                while let Some((k, a, b)) = j.next_pair() {
                    assert_eq!((a.seq, b.seq), (k, k));
                    paired.push(k);
                    moved = true;
                }
                expired.extend(j.expire());
                if !moved {
                    return (paired, expired);
                }
            }
        }
    }

    /// An upstream replica killed with the odd frames 11-19 in hand and in its queue: their
    /// depth (`b`) waits, but the join keeps taking depth, so the even frames and the
    /// restarted replica's odd ones pair as they come, and the lost ones expire.
    #[test]
    fn lost_partners_neither_stall_the_join_nor_cost_later_frames() {
        let mut j: Join<S, S> = Join::new(JoinLimits {
            max_held: 64,
            overtaken: 22,
            ..LIMITS
        });
        let lost = [11u64, 13, 15, 17, 19];
        let mut q = Queues {
            a: Default::default(),
            b: Default::default(),
        };
        let mut paired = Vec::new();
        for seq in 10..40u64 {
            q.b.push_back(seq);
            if !lost.contains(&seq) {
                q.a.push_back(seq);
            }
            let (p, e) = q.step(&mut j);
            paired.extend(p);
            assert!(e.iter().all(|k| lost.contains(k)), "{e:?} expired");
            assert!(q.b.len() <= 1, "depth waits in its queue: {:?}", q.b);
        }
        let expected: Vec<u64> = (10..40).filter(|k| !lost.contains(k)).collect();
        assert_eq!(paired, expected);
        // 25 pairs in all: 11, 13 and 15 (1, 2 and 3 pairs before them) were overtaken by
        // 22 by frame 39; 17 and 19 go with the next two pairs.
        assert_eq!(j.held(), (0, 2));
        for (seq, gone) in [(40, 17), (41, 19)] {
            q.a.push_back(seq);
            q.b.push_back(seq);
            let (p, e) = q.step(&mut j);
            assert_eq!((p, e), (vec![seq], vec![gone]));
        }
        assert_eq!(j.held(), (0, 0));
    }

    /// Depth (`b`) ahead of its segments stops at `max_ahead`; segments newer than every
    /// held depth open it again.
    #[test]
    fn backpressure_ahead_of_the_newest_pair_and_no_deadlock() {
        let mut j: Join<S, S> = Join::new(LIMITS);
        let mut q = Queues {
            a: Default::default(),
            b: (0..10).collect(),
        };
        q.step(&mut j);
        assert_eq!(
            j.held(),
            (0, 3),
            "three depths ahead, the rest wait upstream"
        );
        assert_eq!(q.b.len(), 7);
        // Three lanes upstream, the first two lost 0-1 and 3-4: only 2 and 5 come.
        q.a.extend([2, 5]);
        let (p, _) = q.step(&mut j);
        assert_eq!(p, vec![2, 5], "5's depth was taken for it");
        assert_eq!(
            j.held(),
            (0, 7),
            "0, 1, 3, 4 behind the newest pair; 6-8 ahead"
        );
        assert_eq!(q.b.len(), 1);
        q.a.extend([6, 7, 8, 9]);
        let (p, _) = q.step(&mut j);
        assert_eq!(p, vec![6, 7, 8, 9]);
        assert!(q.b.is_empty());
    }

    #[test]
    fn a_still_graph_expires_nothing() {
        let mut j: Join<S, S> = Join::new(LIMITS);
        j.push_a(5, s(5));
        j.push_a(4, s(4));
        assert!(j.expire().is_empty(), "no pair done yet");
        for seq in 6..9 {
            j.push_b(seq, s(seq));
            j.push_a(seq, s(seq));
            assert!(j.next_pair().is_some());
            assert!(j.expire().is_empty(), "{} pairs past 4 and 5", seq - 5);
        }
        // However long the graph now stands still, nothing more is dropped; one more pair:
        assert!(j.expire().is_empty());
        j.push_b(9, s(9));
        j.push_a(9, s(9));
        assert!(j.next_pair().is_some());
        assert_eq!(j.expire(), vec![4, 5]);
    }

    #[test]
    fn max_held_drops_the_oldest_and_duplicates_replace() {
        let mut j: Join<S, S> = Join::new(JoinLimits {
            max_held: 4,
            ..LIMITS
        });
        for seq in 0..4 {
            assert!(j.push_a(seq, s(seq)).is_empty());
        }
        assert_eq!(j.push_a(9, s(9)), vec![0]);
        assert_eq!(j.push_a(9, s(9)), vec![9]);
        assert_eq!(j.held(), (4, 0));
        assert_eq!(j.shared(), (3, 0));
    }

    #[test]
    fn drop_overtaken_keeps_only_newer_than_the_newest_pair() {
        let mut j: Join<S, S> = Join::new(LIMITS);
        for seq in [1, 2, 4] {
            j.push_a(seq, s(seq));
        }
        j.push_b(3, s(3));
        j.push_b(2, s(2));
        assert_eq!(j.next_pair().map(|p| p.0), Some(2));
        assert_eq!(j.drop_overtaken(), vec![1]);
        assert_eq!(j.held(), (1, 1));
    }
}
