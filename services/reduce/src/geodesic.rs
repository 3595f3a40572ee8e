//! Neighbourhood graph and geodesic (shortest-path) distances from the landmarks.

use petgraph::algo::dijkstra;
use petgraph::graph::{NodeIndex, UnGraph};
use petgraph::unionfind::UnionFind;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::knn::{Centred, knn, nearest_foreign};
use crate::{LandmarkSelection, ReduceError};

/// The symmetrised kNN graph: an edge joins i and j when either is among the other's k
/// nearest neighbours (as in Tenenbaum et al. and scikit-learn), weighted by Euclidean length.
pub(crate) struct NeighbourGraph {
    pub graph: UnGraph<(), f64, u32>,
    /// Edges added to join disconnected components (0 when the kNN graph was connected).
    pub bridges: usize,
    /// Distance of every point to its nearest other point.
    pub nearest: Vec<f32>,
}

pub(crate) fn build_graph(c: &Centred, k: usize) -> NeighbourGraph {
    let n = c.n;
    let nb = knn(c, k);
    let nearest = nb
        .iter()
        .map(|l| l.first().map_or(0.0, |&(d, _)| d))
        .collect();
    let mut edges: Vec<(u32, u32, f32)> = Vec::with_capacity(n * k);
    for (i, list) in nb.iter().enumerate() {
        for &(d, j) in list {
            let i = i as u32;
            edges.push((i.min(j), i.max(j), d));
        }
    }
    edges.sort_by(|a, b| (a.0, a.1).cmp(&(b.0, b.1)).then(a.2.total_cmp(&b.2)));
    edges.dedup_by(|a, b| a.0 == b.0 && a.1 == b.1);

    // Join components by their closest pair (Borůvka rounds: each component links to its
    // nearest foreign point), the same repair scikit-learn applies. This keeps every
    // geodesic finite; falling back to Euclidean distances instead would silently change the
    // metric for the whole data set. Rounds are at most log2(components).
    let mut uf = UnionFind::<u32>::new(n);
    for e in &edges {
        uf.union(e.0, e.1);
    }
    let mut bridges = 0;
    loop {
        let labels = uf.clone().into_labeling();
        let comp: Vec<usize> = labels.iter().map(|&l| l as usize).collect();
        let mut roots = comp.clone();
        roots.sort_unstable();
        roots.dedup();
        if roots.len() <= 1 {
            break;
        }
        let foreign = nearest_foreign(c, &comp);
        // Per component, its shortest outgoing link (ties by point index: deterministic).
        let mut best: Vec<Option<(f32, u32, u32)>> = vec![None; n];
        for (i, f) in foreign.iter().enumerate() {
            if let Some((d, j)) = *f {
                let slot = &mut best[comp[i]];
                if slot.is_none_or(|b| d < b.0) {
                    *slot = Some((d, i as u32, j));
                }
            }
        }
        for (d, i, j) in best.into_iter().flatten() {
            if uf.union(i, j) {
                edges.push((i.min(j), i.max(j), d));
                bridges += 1;
            }
        }
    }
    if bridges > 0 {
        tracing::warn!(
            bridges,
            "kNN graph was disconnected; joined components by their closest pairs"
        );
    }
    let mut graph = UnGraph::<(), f64, u32>::with_capacity(n, edges.len());
    for _ in 0..n {
        graph.add_node(());
    }
    for (a, b, d) in edges {
        graph.add_edge(
            NodeIndex::new(a as usize),
            NodeIndex::new(b as usize),
            f64::from(d),
        );
    }
    NeighbourGraph {
        graph,
        bridges,
        nearest,
    }
}

/// Shortest-path lengths from `src` to every node.
fn sssp(g: &UnGraph<(), f64, u32>, src: usize) -> Vec<f64> {
    let scores = dijkstra(g, NodeIndex::new(src), None, |e| *e.weight());
    let mut row = vec![f64::INFINITY; g.node_count()];
    for (node, d) in scores {
        row[node.index()] = d;
    }
    row
}

/// Chooses `m` landmarks and returns them with their geodesic distance rows (m x n).
///
/// `MaxMin` (de Silva & Tenenbaum) starts from a seeded random point and repeatedly adds the
/// point farthest (geodesically) from all chosen ones: better coverage of the manifold for the
/// same m, but its Dijkstra runs are sequential. `Random` draws m distinct points and runs the
/// Dijkstra searches in parallel.
pub(crate) fn landmarks(
    g: &UnGraph<(), f64, u32>,
    m: usize,
    selection: LandmarkSelection,
    seed: u64,
) -> Result<(Vec<u32>, Vec<Vec<f64>>), ReduceError> {
    let n = g.node_count();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (idx, rows) = match selection {
        LandmarkSelection::Random => {
            let mut idx: Vec<usize> = rand::seq::index::sample(&mut rng, n, m).into_vec();
            idx.sort_unstable();
            let rows: Vec<Vec<f64>> = idx.par_iter().map(|&s| sssp(g, s)).collect();
            (idx, rows)
        }
        LandmarkSelection::MaxMin => {
            let mut idx = Vec::with_capacity(m);
            let mut rows: Vec<Vec<f64>> = Vec::with_capacity(m);
            let mut next = rng.random_range(0..n);
            let mut mind = vec![f64::INFINITY; n];
            while idx.len() < m {
                let row = sssp(g, next);
                for (a, &b) in mind.iter_mut().zip(&row) {
                    *a = a.min(b);
                }
                idx.push(next);
                rows.push(row);
                // Farthest point from the chosen set; first index wins ties.
                let mut far = (0usize, f64::NEG_INFINITY);
                for (i, &d) in mind.iter().enumerate() {
                    if d > far.1 {
                        far = (i, d);
                    }
                }
                if far.1 <= 0.0 {
                    // Every remaining point duplicates a landmark; no distinct landmark left.
                    break;
                }
                next = far.0;
            }
            (idx, rows)
        }
    };
    if rows.iter().any(|r| r.iter().any(|d| !d.is_finite())) {
        return Err(ReduceError::Numerical(
            "unreachable node after joining components".into(),
        ));
    }
    Ok((idx.into_iter().map(|i| i as u32).collect(), rows))
}
