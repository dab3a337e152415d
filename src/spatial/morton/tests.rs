//! The Morton index's own tests: thread and instruction-set independence, the code.

use super::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn results_do_not_depend_on_threads_or_instruction_set() {
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let a = (0..20000)
        .map(|_| [0, 1, 2].map(|_| rng.random_range(-30.0..30.0)))
        .collect::<Vec<Point>>();
    let b = (0..7000)
        .map(|_| [0, 1, 2].map(|_| rng.random_range(-30.0..30.0)))
        .collect::<Vec<Point>>();
    let (ia, ib) = (
        NeighbourIndex::new(&a).unwrap(),
        NeighbourIndex::new(&b).unwrap(),
    );
    let parallel = ib.distances_in_query_order(&ia);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let serial = pool.install(|| ib.distances_in_query_order(&ia));
    assert_eq!(parallel, serial);
    // The portable kernel, called directly, against whatever the dispatch picked.
    let runs = Queries::of_index(&ia);
    let mut portable = vec![0.0; ia.len()];
    ib.search_runs(&runs, &runs.runs, &mut portable, &|index, q, leaf| {
        index.leaf_min_f64(q, leaf)
    });
    assert_eq!(parallel, portable);
}

#[test]
fn morton_code_interleaves_bits() {
    assert_eq!(morton_code(1, 0, 0), 0b001);
    assert_eq!(morton_code(0, 1, 0), 0b010);
    assert_eq!(morton_code(0, 0, 1), 0b100);
    assert_eq!(morton_code(3, 0, 0), 0b001_001);
    assert_eq!(morton_code(0xffff, 0xffff, 0xffff), (1u64 << 48) - 1);
}

/// Quantised so that exact distance ties occur, with a far outlier among the queries.
fn quantised_cloud(n: usize, seed: u64) -> Vec<Point> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut cloud: Vec<Point> = (0..n)
        .map(|_| {
            [
                rng.random_range(-40..40) as f32 * 0.25,
                rng.random_range(-40..40) as f32 * 0.25,
                rng.random_range(-8..8) as f32 * 0.25,
            ]
        })
        .collect();
    cloud.push([500.0, -300.0, 40.0]);
    cloud
}

#[test]
fn nearest_with_index_is_the_brute_force_minimum_in_any_query_order() {
    let target = quantised_cloud(3000, 5);
    let index = NeighbourIndex::new(&target).unwrap();
    let queries = quantised_cloud(5000, 6);
    let distances = |q: Point| {
        target.iter().map(move |p| {
            let (dx, dy, dz) = (q[0] - p[0], q[1] - p[1], q[2] - p[2]);
            dx * dx + dy * dy + dz * dz
        })
    };
    let in_order = index.nearest_of_sequence(&queries);
    let sorted_first = index.nearest_all(&queries);
    let mut ties = 0;
    for (i, &q) in queries.iter().enumerate() {
        let want = distances(q).fold(f32::INFINITY, f32::min);
        ties += usize::from(distances(q).filter(|&d| d == want).count() > 1);
        for found in [in_order[i], sorted_first[i]] {
            assert_eq!(found.distance_squared, want, "query {i} {q:?}");
            let p = target[found.index];
            let (dx, dy, dz) = (q[0] - p[0], q[1] - p[1], q[2] - p[2]);
            assert_eq!(
                dx * dx + dy * dy + dz * dz,
                want,
                "query {i}: the index is that far"
            );
        }
    }
    assert!(ties > 100, "{ties} queries with tied nearest points");
    // Threads and the kernel's instruction set change nothing, ties included.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    assert_eq!(
        pool.install(|| index.nearest_of_sequence(&queries)),
        in_order
    );
    let sequence = Queries::of_sequence(&queries);
    let mut portable = vec![Neighbour::default(); queries.len()];
    index.search_runs(
        &sequence,
        &sequence.runs,
        &mut portable,
        &|index, q, leaf| index.leaf_nearest(q, leaf),
    );
    assert_eq!(portable, in_order);
    assert!(index.nearest_all(&[]).is_empty() && index.nearest_of_sequence(&[]).is_empty());
}
