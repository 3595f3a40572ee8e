#![allow(dead_code, clippy::needless_range_loop)]
//! Helpers shared by the integration tests.

/// Total least-squares plane `[nx, ny, nz, d]` (n . p + d = 0, d >= 0) and the RMS of the
/// point-to-plane residuals.
pub fn fit_plane(pts: &[[f64; 3]]) -> ([f64; 4], f64) {
    let n = pts.len() as f64;
    let mut c = [0.0; 3];
    for p in pts {
        for k in 0..3 {
            c[k] += p[k] / n;
        }
    }
    let mut a = [[0.0f64; 3]; 3];
    for p in pts {
        let q = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
        for i in 0..3 {
            for j in 0..3 {
                a[i][j] += q[i] * q[j];
            }
        }
    }
    // Jacobi eigen decomposition of the symmetric 3x3 scatter matrix.
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..50 {
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-30 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let cs = 1.0 / (t * t + 1.0).sqrt();
            let sn = t * cs;
            for k in 0..3 {
                let akp = a[k][p];
                let akq = a[k][q];
                a[k][p] = cs * akp - sn * akq;
                a[k][q] = sn * akp + cs * akq;
            }
            for k in 0..3 {
                let apk = a[p][k];
                let aqk = a[q][k];
                a[p][k] = cs * apk - sn * aqk;
                a[q][k] = sn * apk + cs * aqk;
            }
            for row in v.iter_mut() {
                let vp = row[p];
                let vq = row[q];
                row[p] = cs * vp - sn * vq;
                row[q] = sn * vp + cs * vq;
            }
        }
    }
    let k = (0..3)
        .min_by(|&i, &j| a[i][i].partial_cmp(&a[j][j]).unwrap())
        .unwrap();
    let mut nrm = [v[0][k], v[1][k], v[2][k]];
    let l = (nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2]).sqrt();
    for x in nrm.iter_mut() {
        *x /= l;
    }
    let mut d = -(nrm[0] * c[0] + nrm[1] * c[1] + nrm[2] * c[2]);
    if d < 0.0 {
        nrm = [-nrm[0], -nrm[1], -nrm[2]];
        d = -d;
    }
    let rms = (a[k][k].max(0.0) / n).sqrt();
    ([nrm[0], nrm[1], nrm[2], d], rms)
}

/// Angle between two unit normals, degrees.
pub fn angle_deg(a: [f64; 4], b: [f64; 4]) -> f64 {
    let c = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]).clamp(-1.0, 1.0);
    c.acos().to_degrees()
}

/// Back-projects pixel `(u, v)` at depth `z` metres.
pub fn back(k: &depthflow_synth::Intrinsics, u: usize, v: usize, z: f64) -> [f64; 3] {
    [
        (u as f64 - k.cx) * z / k.fx,
        (v as f64 - k.cy) * z / k.fy,
        z,
    ]
}

/// Plane fit to the valid pixels of a `w x h` mm depth window, with two rounds of 3-sigma
/// rejection. Returns (RMS residual m, mean depth m, points used) or None if too few.
pub fn patch_residual(
    depth: &[u16],
    width: usize,
    k: &depthflow_synth::Intrinsics,
    (u0, v0, w, h): (usize, usize, usize, usize),
) -> Option<(f64, f64, usize)> {
    let mut pts = Vec::new();
    for v in v0..v0 + h {
        for u in u0..u0 + w {
            let z = depth[v * width + u];
            if z > 0 {
                pts.push(back(k, u, v, z as f64 / 1000.0));
            }
        }
    }
    if pts.len() < w * h * 9 / 10 {
        return None;
    }
    let mut keep = pts.clone();
    let mut res = (0.0, 0.0, 0);
    for _ in 0..3 {
        let (p, rms) = fit_plane(&keep);
        let zm = keep.iter().map(|q| q[2]).sum::<f64>() / keep.len() as f64;
        res = (rms, zm, keep.len());
        keep = pts
            .iter()
            .copied()
            .filter(|q| (p[0] * q[0] + p[1] * q[1] + p[2] * q[2] + p[3]).abs() < 3.0 * rms)
            .collect();
        if keep.len() < 10 {
            return None;
        }
    }
    Some(res)
}

/// Fraction of invalid pixels near horizontal depth edges: along each row, two valid pixels
/// at most 30 px apart with only invalid pixels between them and a jump of more than `jump`
/// mm (and at most 30 cm: object-on-support edges, not the table edge over the floor) mark
/// the gap and `r` px on both sides. Returns (fraction, pixels marked).
pub fn edge_invalid_fraction(
    depth: &[u16],
    w: usize,
    h: usize,
    r: usize,
    jump: u16,
) -> (f64, usize) {
    let max_jump = 300u16;
    let mut near = vec![false; w * h];
    for v in 0..h {
        let row = &depth[v * w..(v + 1) * w];
        let mut last: Option<usize> = None;
        for u in 0..w {
            if row[u] == 0 {
                continue;
            }
            if let Some(l) = last
                && u - l <= 30
                && row[u].abs_diff(row[l]) > jump
                && row[u].abs_diff(row[l]) <= max_jump
            {
                for x in l.saturating_sub(r)..(u + r + 1).min(w) {
                    near[v * w + x] = true;
                }
            }
            last = Some(u);
        }
    }
    let mut n = 0;
    let mut bad = 0;
    for i in 0..w * h {
        if near[i] {
            n += 1;
            if depth[i] == 0 {
                bad += 1;
            }
        }
    }
    (bad as f64 / n.max(1) as f64, n)
}
