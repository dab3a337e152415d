//! Earth mover's distance between two clouds. The paper reports EMD but the reference code
//! implements none (REFERENCE.md §3, defect 5), so this module defines it:
//!
//! 1. **Subsample.** A cloud with more than `N` points (`emd_points`, default
//!    [`DEFAULT_EMD_POINTS`]) is replaced by `N` of its points drawn uniformly without
//!    replacement, with `ChaCha8Rng::seed_from_u64(seed)` (prediction first, then ground truth,
//!    from the same stream). A cloud with at most `N` points is used whole, in its own order.
//! 2. **Match.** With `n ≤ m` the sizes of the smaller and larger (sub)cloud, EMD is the minimum,
//!    over one-to-one assignments of every point of the smaller cloud to a distinct point of the
//!    larger, of the *mean* Euclidean distance (metres) of the assigned pairs. For equal sizes —
//!    the usual case, both scans subsampled to `N` — this is the exact 1-Wasserstein distance
//!    between the two uniform empirical distributions. For unequal sizes it is the optimal
//!    partial matching that `scipy.optimize.linear_sum_assignment` computes on the rectangular
//!    `n × m` distance matrix.
//! 3. **Solve.** [`emd`] solves the assignment exactly (shortest augmenting paths with
//!    potentials, `O(n² m)`; ~0.1 s for N = 1024). [`emd_approximate`] uses Bertsekas' auction
//!    algorithm with ε-scaling on the same problem; its result is at least the exact value and
//!    at most [`AUCTION_EPSILON`] metres above it, and it needs `O(m)` memory instead of `n × m`,
//!    so it reaches larger `N`.
//!
//! The subsample makes EMD a noisy estimate: two subsamples of the *same* scan are not at
//! distance 0. Compare methods with the same `N` and seed.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::geometry::Point;

/// Default points per cloud for EMD. Exact assignment takes ~0.1 s per scan at this size (8×
/// per doubling); on two real consecutive scans the subsampling noise it leaves is large
/// (EMD 2.5 m at 512 points, 1.6 m at 1024, 1.3 m at 2048), so compare runs at equal N.
pub const DEFAULT_EMD_POINTS: usize = 1024;

/// Final ε of the auction, metres per point: the approximate EMD exceeds the exact one by at
/// most this.
pub const AUCTION_EPSILON: f64 = 1e-4;

/// The point sets EMD compares: each cloud subsampled to at most `max_points` (see module docs).
pub fn emd_subsamples(
    pred: &[Point],
    gt: &[Point],
    max_points: usize,
    seed: u64,
) -> Result<(Vec<Point>, Vec<Point>)> {
    if max_points == 0 {
        return Err(Error::invalid(
            "EMD needs at least one point per cloud (emd_points = 0)",
        ));
    }
    for (what, cloud) in [("prediction", pred), ("ground truth", gt)] {
        crate::spatial::validate_cloud(cloud, what)?;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut pick = |cloud: &[Point]| -> Vec<Point> {
        if cloud.len() <= max_points {
            cloud.to_vec()
        } else {
            rand::seq::index::sample(&mut rng, cloud.len(), max_points)
                .iter()
                .map(|i| cloud[i])
                .collect()
        }
    };
    let a = pick(pred);
    let b = pick(gt);
    Ok((a, b))
}

/// Euclidean distance in `f64`.
fn distance(a: Point, b: Point) -> f64 {
    let d: f64 = (0..3).map(|k| (a[k] as f64 - b[k] as f64).powi(2)).sum();
    d.sqrt()
}

/// Exact EMD (module docs) between `pred` and `gt`, subsampled to `max_points` with `seed`.
pub fn emd(pred: &[Point], gt: &[Point], max_points: usize, seed: u64) -> Result<f64> {
    let (a, b) = emd_subsamples(pred, gt, max_points, seed)?;
    let (rows, cols) = if a.len() <= b.len() {
        (&a, &b)
    } else {
        (&b, &a)
    };
    let cost: Vec<f64> = rows
        .iter()
        .flat_map(|&r| cols.iter().map(move |&c| distance(r, c)))
        .collect();
    let assignment = linear_sum_assignment(&cost, rows.len(), cols.len())?;
    let total: f64 = assignment
        .iter()
        .enumerate()
        .map(|(i, &j)| cost[i * cols.len() + j])
        .sum();
    Ok(total / rows.len() as f64)
}

/// Minimum-cost assignment of every row of the row-major `rows × cols` matrix `cost`
/// (`rows ≤ cols`) to a distinct column; returns the column of each row. Shortest augmenting
/// paths with dual potentials (the Hungarian method in Jonker-Volgenant form), `O(rows² cols)`.
pub fn linear_sum_assignment(cost: &[f64], rows: usize, cols: usize) -> Result<Vec<usize>> {
    if rows > cols || cost.len() != rows * cols {
        return Err(Error::invalid(format!(
            "assignment needs rows <= cols and a {rows}x{cols} matrix, got {} entries",
            cost.len()
        )));
    }
    if let Some(bad) = cost.iter().find(|c| !c.is_finite()) {
        return Err(Error::invalid(format!(
            "assignment cost {bad} is not finite"
        )));
    }
    // Column 0 is a virtual column from which each new row's augmenting path starts; rows and
    // columns are 1-based inside, as in the textbook formulation.
    let mut row_potential = vec![0.0f64; rows + 1];
    let mut col_potential = vec![0.0f64; cols + 1];
    let mut row_of_col = vec![0usize; cols + 1];
    let mut previous = vec![0usize; cols + 1];
    let mut slack = vec![0.0f64; cols + 1];
    let mut done = vec![false; cols + 1];
    for row in 1..=rows {
        row_of_col[0] = row;
        let mut col = 0usize;
        slack.iter_mut().for_each(|s| *s = f64::INFINITY);
        done.iter_mut().for_each(|d| *d = false);
        loop {
            done[col] = true;
            let i = row_of_col[col];
            let base = (i - 1) * cols;
            let mut delta = f64::INFINITY;
            let mut next = 0usize;
            for j in 1..=cols {
                if !done[j] {
                    let reduced = cost[base + j - 1] - row_potential[i] - col_potential[j];
                    if reduced < slack[j] {
                        slack[j] = reduced;
                        previous[j] = col;
                    }
                    if slack[j] < delta {
                        delta = slack[j];
                        next = j;
                    }
                }
            }
            for j in 0..=cols {
                if done[j] {
                    row_potential[row_of_col[j]] += delta;
                    col_potential[j] -= delta;
                } else {
                    slack[j] -= delta;
                }
            }
            col = next;
            if row_of_col[col] == 0 {
                break;
            }
        }
        // Flip the augmenting path back to the virtual column.
        while col != 0 {
            let from = previous[col];
            row_of_col[col] = row_of_col[from];
            col = from;
        }
    }
    let mut assignment = vec![0usize; rows];
    for j in 1..=cols {
        if row_of_col[j] != 0 {
            assignment[row_of_col[j] - 1] = j - 1;
        }
    }
    Ok(assignment)
}

/// Approximate EMD (module docs) by the auction algorithm: at least the exact value and at
/// most [`AUCTION_EPSILON`] above it, on the same subsamples as [`emd`].
pub fn emd_approximate(pred: &[Point], gt: &[Point], max_points: usize, seed: u64) -> Result<f64> {
    let (a, b) = emd_subsamples(pred, gt, max_points, seed)?;
    let (rows, cols) = if a.len() <= b.len() {
        (&a, &b)
    } else {
        (&b, &a)
    };
    let assignment = auction_assignment(rows, cols);
    let total: f64 = rows
        .iter()
        .zip(&assignment)
        .map(|(&r, &j)| distance(r, cols[j]))
        .sum();
    Ok(total / rows.len() as f64)
}

/// Auction assignment of every point of `rows` to a distinct point of `cols` (`rows ≤ cols`),
/// minimising the total distance to within `rows × AUCTION_EPSILON`. Costs are computed on the
/// fly, so memory is `O(cols)`. The problem is made square with `cols - rows` dummy bidders of
/// cost 0, which take the columns nobody needs.
fn auction_assignment(rows: &[Point], cols: &[Point]) -> Vec<usize> {
    let n = cols.len();
    let (xs, ys, zs): (Vec<f64>, Vec<f64>, Vec<f64>) = (
        cols.iter().map(|p| p[0] as f64).collect(),
        cols.iter().map(|p| p[1] as f64).collect(),
        cols.iter().map(|p| p[2] as f64).collect(),
    );
    let mut price = vec![0.0f64; n];
    let mut owner = vec![usize::MAX; n];
    let mut assigned = vec![usize::MAX; n];
    // ε-scaling: start near the cost range and shrink 8× per phase. An assignment in ε-complementary
    // slackness is within n·ε of optimal (Bertsekas), so the final ε below bounds the excess of
    // the mean over the real bidders by AUCTION_EPSILON.
    let (lo, hi) = crate::spatial::bounds(cols);
    let diameter = distance(lo, hi).max(1e-9);
    let final_epsilon = AUCTION_EPSILON * rows.len() as f64 / n as f64;
    let mut epsilon = (diameter / 4.0).max(final_epsilon);
    let mut values = vec![0.0f64; n];
    loop {
        owner.iter_mut().for_each(|o| *o = usize::MAX);
        assigned.iter_mut().for_each(|a| *a = usize::MAX);
        let mut unassigned: Vec<usize> = (0..n).rev().collect();
        while let Some(bidder) = unassigned.pop() {
            // Value of each column to this bidder: -(cost + price); dummies have cost 0.
            if let Some(&p) = rows.get(bidder) {
                let (px, py, pz) = (p[0] as f64, p[1] as f64, p[2] as f64);
                for j in 0..n {
                    let (dx, dy, dz) = (xs[j] - px, ys[j] - py, zs[j] - pz);
                    values[j] = -(dx * dx + dy * dy + dz * dz).sqrt() - price[j];
                }
            } else {
                for j in 0..n {
                    values[j] = -price[j];
                }
            }
            let (mut best, mut best_value, mut second_value) =
                (0usize, f64::NEG_INFINITY, f64::NEG_INFINITY);
            for (j, &v) in values.iter().enumerate() {
                if v > best_value {
                    second_value = best_value;
                    best_value = v;
                    best = j;
                } else if v > second_value {
                    second_value = v;
                }
            }
            let raise = if second_value.is_finite() {
                best_value - second_value
            } else {
                0.0
            };
            price[best] += raise + epsilon;
            if owner[best] != usize::MAX {
                let outbid = owner[best];
                assigned[outbid] = usize::MAX;
                unassigned.push(outbid);
            }
            owner[best] = bidder;
            assigned[bidder] = best;
        }
        if epsilon <= final_epsilon {
            break;
        }
        epsilon = (epsilon / 8.0).max(final_epsilon);
    }
    assigned.truncate(rows.len());
    assigned
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::uniform_box_cloud;
    use rand::Rng;

    /// Exhaustive minimum over all injective assignments of rows into columns.
    fn brute_force(cost: &[f64], rows: usize, cols: usize) -> f64 {
        fn go(
            cost: &[f64],
            rows: usize,
            cols: usize,
            row: usize,
            used: &mut Vec<bool>,
            acc: f64,
            best: &mut f64,
        ) {
            if row == rows {
                *best = best.min(acc);
                return;
            }
            for j in 0..cols {
                if !used[j] {
                    used[j] = true;
                    go(
                        cost,
                        rows,
                        cols,
                        row + 1,
                        used,
                        acc + cost[row * cols + j],
                        best,
                    );
                    used[j] = false;
                }
            }
        }
        let mut best = f64::INFINITY;
        go(cost, rows, cols, 0, &mut vec![false; cols], 0.0, &mut best);
        best
    }

    #[test]
    fn assignment_is_optimal_on_small_random_matrices() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        for (rows, cols) in [(1, 1), (3, 3), (5, 7), (6, 6), (4, 8), (7, 7)] {
            let cost: Vec<f64> = (0..rows * cols)
                .map(|_| rng.random_range(0.0..10.0))
                .collect();
            let assignment = linear_sum_assignment(&cost, rows, cols).unwrap();
            let mut seen = assignment.clone();
            seen.sort();
            seen.dedup();
            assert_eq!(seen.len(), rows, "columns used twice");
            let total: f64 = assignment
                .iter()
                .enumerate()
                .map(|(i, &j)| cost[i * cols + j])
                .sum();
            let want = brute_force(&cost, rows, cols);
            assert!(
                (total - want).abs() < 1e-9,
                "{rows}x{cols}: {total} vs {want}"
            );
        }
        assert!(linear_sum_assignment(&[1.0, 2.0], 2, 1).is_err());
        assert!(linear_sum_assignment(&[f64::NAN], 1, 1).is_err());
    }

    fn cloud(rng: &mut ChaCha8Rng, n: usize) -> Vec<Point> {
        uniform_box_cloud(rng, n, [5.0, 5.0, 1.0])
    }

    #[test]
    fn emd_of_a_cloud_with_itself_or_a_translation() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let a = cloud(&mut rng, 200);
        assert_eq!(emd(&a, &a, 512, 0).unwrap(), 0.0);
        // A rigid shift by 0.01 m moves every point by exactly that, and no matching is cheaper
        // (the mean displacement is at least the displacement of the means).
        let shifted: Vec<Point> = a.iter().map(|p| [p[0] + 0.01, p[1], p[2]]).collect();
        let e = emd(&a, &shifted, 512, 0).unwrap();
        assert!((e - 0.01).abs() < 1e-6, "{e}");
    }

    #[test]
    fn subsampling_is_seeded_and_only_above_the_limit() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let big = cloud(&mut rng, 3000);
        let small = cloud(&mut rng, 100);
        let (a, b) = emd_subsamples(&big, &small, 256, 5).unwrap();
        assert_eq!((a.len(), b.len()), (256, 100));
        assert_eq!(b, small, "a cloud under the limit is used whole");
        let (again, _) = emd_subsamples(&big, &small, 256, 5).unwrap();
        assert_eq!(a, again);
        let (other, _) = emd_subsamples(&big, &small, 256, 6).unwrap();
        assert_ne!(a, other);
        assert_eq!(
            emd(&big, &small, 256, 5).unwrap(),
            emd(&big, &small, 256, 5).unwrap()
        );
        assert!(emd(&big, &small, 0, 5).is_err());
        assert!(emd(&[], &small, 10, 5).is_err());
        assert!(emd(&[[f32::NAN, 0.0, 0.0]], &small, 10, 5).is_err());
    }

    #[test]
    fn auction_is_within_epsilon_of_exact() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        for (n, m) in [(60, 60), (40, 90), (1, 5)] {
            let a = cloud(&mut rng, n);
            let b = cloud(&mut rng, m);
            let exact = emd(&a, &b, 1000, 0).unwrap();
            let approx = emd_approximate(&a, &b, 1000, 0).unwrap();
            assert!(
                approx >= exact - 1e-12 && approx <= exact + AUCTION_EPSILON,
                "{n}x{m}: {approx} vs {exact}"
            );
            // The definition is symmetric.
            assert!((emd(&b, &a, 1000, 0).unwrap() - exact).abs() < 1e-12);
        }
    }
}
