//! Recall@1/5/10 m of the top-1, top-5 and top-1 % results with their upper bounds, and the
//! recall@N curve. Distances are 2-D, in metres, in one local East-North frame for queries and
//! tiles (float64), inclusive of the threshold.

/// Recall thresholds in metres.
pub const THRESHOLDS_M: [f64; 3] = [1.0, 5.0, 10.0];
/// The recall@N curve runs over N = 1..=CURVE_N.
pub const CURVE_N: usize = 25;
/// Recall tables of a retrieval.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Recalls {
    pub queries: usize,
    pub database: usize,
    /// k of each row: 1, 5 and the top-1 % k.
    pub k: [usize; 3],
    /// `recall[row][threshold]`: rows top-1, top-5, top-1 %; thresholds 1, 5, 10 m.
    pub recall: [[f64; 3]; 3],
    /// Share of queries with any database entry within each threshold (the ceiling of every
    /// recall).
    pub upper_bound: [f64; 3],
    /// `curve[n - 1][threshold]`: recall of the top-n results, n = 1..=25.
    pub curve: Vec<[f64; 3]>,
}

/// The distance of two East-North points, m.
pub(crate) fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Recalls of `top` (from [`crate::net::retrieval::top_k`], at least `max(25, top-1 % k)` long or the whole database)
/// for queries at `query_xy` and a database at `db_xy`.
pub fn recalls(top: &[Vec<(usize, f32)>], query_xy: &[[f64; 2]], db_xy: &[[f64; 2]]) -> Recalls {
    let q = query_xy.len().max(1) as f64;
    let k = [1, 5, top_one_percent(db_xy.len())];
    // the rank of the first hit per query and threshold
    let first_hit: Vec<[usize; 3]> = top
        .iter()
        .zip(query_xy)
        .map(|(t, &xy)| {
            std::array::from_fn(|x| {
                t.iter().position(|&(j, _)| dist(db_xy[j], xy) <= THRESHOLDS_M[x]).map_or(usize::MAX, |r| r + 1)
            })
        })
        .collect();
    let share = |n: usize, x: usize| first_hit.iter().filter(|h| h[x] <= n).count() as f64 / q;
    let upper_bound = std::array::from_fn(|x| {
        query_xy.iter().filter(|&&xy| db_xy.iter().any(|&d| dist(d, xy) <= THRESHOLDS_M[x])).count() as f64 / q
    });
    Recalls {
        queries: query_xy.len(),
        database: db_xy.len(),
        k,
        recall: std::array::from_fn(|r| std::array::from_fn(|x| share(k[r], x))),
        upper_bound,
        curve: (1..=CURVE_N).map(|n| std::array::from_fn(|x| share(n, x))).collect(),
    }
}

impl Recalls {
    /// The 3 x 3 table (and the upper bounds) as text.
    pub fn table(&self) -> String {
        let mut s = format!(
            "{} queries, {} database tiles (top-1 % = top-{})\n{:<10}{:>9}{:>9}{:>9}\n",
            self.queries, self.database, self.k[2], "recall", "@1 m", "@5 m", "@10 m"
        );
        for (name, row) in ["top-1", "top-5", "top-1 %"].iter().zip(&self.recall) {
            s += &format!("{name:<10}{:>9.4}{:>9.4}{:>9.4}\n", row[0], row[1], row[2]);
        }
        let u = self.upper_bound;
        s += &format!("{:<10}{:>9.4}{:>9.4}{:>9.4}\n", "ceiling", u[0], u[1], u[2]);
        s
    }
}

/// `k` of the top-1 % results: `max(1, ⌊0.01 N⌋)`.
pub fn top_one_percent(n_db: usize) -> usize {
    (n_db / 100).max(1)
}
