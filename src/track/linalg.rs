//! The small linear algebra of the scan odometry ([`super::icp`]): 3-vectors, rigid transforms
//! of points, the eigen-decomposition of a symmetric 3 x 3 matrix, rotation vectors and 6 x 6
//! linear systems.

use crate::geo::positions::Pose;

pub(super) type V3 = [f64; 3];

pub(super) fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub(super) fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(super) fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

pub(super) fn apply(t: &Pose, p: V3) -> V3 {
    [0, 1, 2].map(|i| t.r[i][0] * p[0] + t.r[i][1] * p[1] + t.r[i][2] * p[2] + t.t[i])
}

/// Eigenvalues and eigenvectors (columns) of a symmetric 3 x 3 matrix, by Jacobi rotations.
pub(super) fn jacobi_eigen(mut a: [[f64; 3]; 3]) -> ([f64; 3], [[f64; 3]; 3]) {
    let mut v = Pose::IDENTITY.r;
    for _ in 0..30 {
        let (mut p, mut q) = (0, 1);
        for (i, j) in [(0, 2), (1, 2)] {
            if a[i][j].abs() > a[p][q].abs() {
                (p, q) = (i, j);
            }
        }
        if a[p][q].abs() < 1e-15 {
            break;
        }
        let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
        let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
        let t = if theta == 0.0 { 1.0 } else { t };
        let (c, s) = (1.0 / (t * t + 1.0).sqrt(), t / (t * t + 1.0).sqrt());
        for row in &mut a {
            let (akp, akq) = (row[p], row[q]);
            row[p] = c * akp - s * akq;
            row[q] = s * akp + c * akq;
        }
        let (rp, rq) = (a[p], a[q]);
        a[p] = [0, 1, 2].map(|k| c * rp[k] - s * rq[k]);
        a[q] = [0, 1, 2].map(|k| s * rp[k] + c * rq[k]);
        for row in &mut v {
            let (vp, vq) = (row[p], row[q]);
            row[p] = c * vp - s * vq;
            row[q] = s * vp + c * vq;
        }
    }
    ([a[0][0], a[1][1], a[2][2]], v)
}

/// The rotation of the rotation vector `w` (Rodrigues).
pub(super) fn rotation(w: V3) -> [[f64; 3]; 3] {
    let th = dot(w, w).sqrt();
    if th < 1e-12 {
        return Pose::IDENTITY.r;
    }
    let k = w.map(|c| c / th);
    let (s, c) = th.sin_cos();
    let kx = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]];
    let mut r = Pose::IDENTITY.r;
    for i in 0..3 {
        for j in 0..3 {
            let kk: f64 = (0..3).map(|m| kx[i][m] * kx[m][j]).sum();
            r[i][j] += s * kx[i][j] + (1.0 - c) * kk;
        }
    }
    r
}

/// `x` with `h x = g` (6 x 6, Gaussian elimination with partial pivoting); `None` if singular.
pub(super) fn solve6(mut h: [[f64; 6]; 6], mut g: [f64; 6]) -> Option<[f64; 6]> {
    for col in 0..6 {
        let piv = (col..6).max_by(|&a, &b| h[a][col].abs().total_cmp(&h[b][col].abs()))?;
        if h[piv][col].abs() < 1e-12 {
            return None;
        }
        h.swap(col, piv);
        g.swap(col, piv);
        let (pivot, gp) = (h[col], g[col]);
        for (row, gr) in h.iter_mut().zip(g.iter_mut()).skip(col + 1) {
            let f = row[col] / pivot[col];
            for (x, p) in row.iter_mut().zip(pivot).skip(col) {
                *x -= f * p;
            }
            *gr -= f * gp;
        }
    }
    let mut x = [0.0; 6];
    for r in (0..6).rev() {
        x[r] = (g[r] - (r + 1..6).map(|c| h[r][c] * x[c]).sum::<f64>()) / h[r][r];
    }
    Some(x)
}
