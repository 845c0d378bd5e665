//! Modal certificates for symmetric topologies (`bd`, `bdl`, symmetric `custom` graphs), whose
//! reduced system is one dense block that no LMI of the search can afford.
//!
//! In a homogeneous platoon the graph couples vehicles through `H = L + diag(a_i0)`: a mode
//! matrix reads `I (x) A + H (x) B` on per-vehicle states. With `H = V diag(lambda) V'`
//! (symmetric), the coordinates `V' (x) I` split every such matrix into one block per
//! eigenvalue of H. The split is not taken on trust from the layout: it is computed on the
//! reduced pair itself. For each eigenvalue of H, the seed rows `(v' (x) I_3) C_e` (the tracking
//! errors combined by its eigenvectors) are closed under right multiplication by both modes;
//! the closures `O_k` are then the rows of a change of coordinates `y = O z` in which both
//! modes are block diagonal, `O M O^-1 = diag(R_k)`, when the row spaces are independent, fill
//! the reduced space and leave (numerically) no coupling. Otherwise (the `observer` strategy's
//! attacked mode runs on the predecessor-only graph, which does not commute with H) there is
//! no split and [`Modal::new`] says so.
//!
//! Each block gets its own small LMI ([`super::joint::BlockLmi`], posed `margin` tighter than
//! the reported rates), and the certificate is `P = O' diag(Q_k) O` in the reduced coordinates,
//! verified there by [`super::verify::verify`] like every other one: the decomposition only
//! proposes P, soundness rests on the check.

use std::ops::Range;

use nalgebra::{DMatrix, SymmetricEigen};

use super::cascade::Cascade;
use super::config::CertificateConfig;
use super::error::CertificateError;
use super::solver::CertificateSolver;
use super::types::Certificate;
use crate::analysis::modes::{Reduced, SUBSPACE_TOL};
use crate::core::Strategy;
use crate::linalg::{null_space, range_space, sym};

/// Eigenvalues of H closer than this (relative) share one block.
const EIGEN_GROUP_TOL: f64 = 1e-9;
/// Largest coupling left between blocks, relative to the largest entry of the transformed
/// modes: above it the split is not a split.
const MAX_COUPLING: f64 = 1e-6;
/// Smallest singular value of `O` relative to its largest: below it the blocks are not
/// independent enough for `P = O' Q O` to keep a usable condition number.
const MIN_INDEPENDENCE: f64 = 1e-6;
/// Relative rank tolerance of the closures: looser than the reduction's, whose quotient keeps
/// directions that are unobservable up to ~1e-8 on bidirectional graphs (they are then the
/// last block, driven by the others).
const CLOSURE_TOL: f64 = 1e-6;
/// Tracking-error outputs per vehicle (p, v, a).
const TRACKING_ROWS: usize = 3;

/// The modal split of one reduced system, solved by the cascade on the modal pair.
pub struct Modal {
    strategy: Strategy,
    control_dt: f64,
    normal: DMatrix<f64>,
    attacked: DMatrix<f64>,
    /// `O`: modal coordinates `y = O z` of the reduced state.
    coords: DMatrix<f64>,
    /// The cascade on `(O Ms O^-1, O Ma O^-1)` with the couplings above the blocks dropped.
    cascade: Cascade,
    /// That modal pair (for the clock certificates, which pose their own cascade on it).
    modal: Reduced,
}

impl Modal {
    /// The modal solver for `reduced`, or `None` when H is not symmetric or the pair does not
    /// split into more than one block, block lower triangular in modal coordinates.
    pub fn new(reduced: &Reduced, cfg: &CertificateConfig) -> Option<Self> {
        let n = reduced.dim();
        let rows = modal_blocks(reduced)?;
        if std::env::var_os("PLATOON_CERT_DEBUG").is_some() {
            eprintln!(
                "modal blocks {:?}",
                rows.iter().map(|r| r.nrows()).collect::<Vec<_>>()
            );
        }
        let mut coords = DMatrix::zeros(n, n);
        let mut ranges = Vec::with_capacity(rows.len());
        let mut off = 0;
        for r in &rows {
            coords.view_mut((off, 0), r.shape()).copy_from(r);
            ranges.push(off..off + r.nrows());
            off += r.nrows();
        }
        let sv = coords.singular_values();
        if sv.min() < MIN_INDEPENDENCE * sv.max() {
            return None;
        }
        let inverse = coords.clone().try_inverse()?;
        let ms = lower_part(&coords * &reduced.normal * &inverse, &ranges)?;
        let ma = lower_part(&coords * &reduced.attacked * &inverse, &ranges)?;
        let modal = Reduced {
            normal: ms,
            attacked: ma,
            error_output: &reduced.error_output * &inverse,
            basis: DMatrix::identity(n, n),
            blocks: ranges.iter().map(|r| r.len()).collect(),
            per_vehicle: true,
            full_dim: n,
            unobservable_dim: 0,
            ..reduced.clone()
        };
        Some(Self {
            strategy: reduced.strategy,
            control_dt: reduced.control_dt,
            normal: reduced.normal.clone(),
            attacked: reduced.attacked.clone(),
            coords,
            cascade: Cascade::new(&modal, cfg)?,
            modal,
        })
    }

    /// `O`: the modal coordinates `y = O z` of the reduced state.
    pub fn coords(&self) -> &DMatrix<f64> {
        &self.coords
    }

    /// The modal pair, block lower triangular with the couplings above the blocks dropped: it
    /// proposes certificates only, which are verified on the reduced pair.
    pub fn modal_pair(&self) -> &Reduced {
        &self.modal
    }

    /// One modal solve at (gs, ga, mu), verified in the reduced coordinates.
    pub fn solve(
        &self,
        gamma_s: f64,
        gamma_a: f64,
        mu: f64,
    ) -> Result<Certificate, CertificateError> {
        let c = self.cascade.solve(gamma_s, gamma_a, mu)?;
        let e = &c.coordinate_scale_log2;
        // V = w' Q w with w = D^-1 y, y = O z: P = O' D^-1 Q D^-1 O.
        let back = |q: &DMatrix<f64>| {
            let unscaled = DMatrix::from_fn(q.nrows(), q.ncols(), |i, j| {
                q[(i, j)] * 2f64.powi(-e[i] - e[j])
            });
            sym(&(self.coords.transpose() * unscaled * &self.coords))
        };
        let ps = back(&c.ps);
        let pa = if mu == 1.0 { ps.clone() } else { back(&c.pa) };
        Certificate::verified(
            self.strategy,
            self.control_dt,
            (&self.normal, &self.attacked),
            (ps, pa),
            (gamma_s, gamma_a, mu),
            Vec::new(),
        )
    }
}

impl CertificateSolver for Modal {
    fn name(&self) -> &'static str {
        "modal"
    }

    fn ga_headroom(&self) -> f64 {
        // Milliseconds per solve (small blocks), as the cascade.
        32.0
    }

    fn solve(&self, gamma_s: f64, gamma_a: f64, mu: f64) -> Result<Certificate, CertificateError> {
        Modal::solve(self, gamma_s, gamma_a, mu)
    }
}

/// `m` with the blocks above the diagonal set to zero, or `None` when they are not negligible
/// (relative to the largest entry): then the modal pair is not block lower triangular.
fn lower_part(mut m: DMatrix<f64>, ranges: &[Range<usize>]) -> Option<DMatrix<f64>> {
    let scale = m.amax().max(f64::MIN_POSITIVE);
    for (a, ra) in ranges.iter().enumerate() {
        for rb in &ranges[a + 1..] {
            let mut upper = m.view_mut((ra.start, rb.start), (ra.len(), rb.len()));
            if upper.amax() > MAX_COUPLING * scale {
                return None;
            }
            upper.fill(0.0);
        }
    }
    Some(m)
}

/// The modal blocks in cascade order (rows of `O`): every closure smaller than the reduced
/// space (those blocks evolve on their own), then the orthonormal complement of their sum (it
/// may be driven by all of them). `None` when nothing splits.
fn modal_blocks(reduced: &Reduced) -> Option<Vec<DMatrix<f64>>> {
    let n = reduced.dim();
    let closures = modal_rows(reduced)?;
    let mut blocks: Vec<DMatrix<f64>> = closures.into_iter().filter(|r| r.nrows() < n).collect();
    let split: usize = blocks.iter().map(|r| r.nrows()).sum();
    if blocks.is_empty() || split > n {
        return None;
    }
    if split < n {
        let mut stacked = DMatrix::zeros(split, n);
        let mut off = 0;
        for r in &blocks {
            stacked.view_mut((off, 0), r.shape()).copy_from(r);
            off += r.nrows();
        }
        let rest = null_space(&stacked, SUBSPACE_TOL).ok()?.transpose();
        if rest.nrows() != n - split {
            return None;
        }
        blocks.push(rest);
    }
    (blocks.len() >= 2).then_some(blocks)
}

/// Orthonormal rows of each modal block: per eigenvalue of H, the closure of its seed rows
/// under both modes. `None`: H not symmetric, or the output not three rows per vehicle.
fn modal_rows(reduced: &Reduced) -> Option<Vec<DMatrix<f64>>> {
    let h = &reduced.graph;
    let followers = h.nrows();
    let c = &reduced.error_output;
    if followers < 2 || h != &h.transpose() || c.nrows() != TRACKING_ROWS * followers {
        return None;
    }
    let eig = SymmetricEigen::new(h.clone());
    let mut order: Vec<usize> = (0..followers).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let scale = eig.eigenvalues.amax().max(1.0);
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for &i in &order {
        match groups.last_mut() {
            Some(g)
                if (eig.eigenvalues[i] - eig.eigenvalues[g[0]]).abs()
                    <= EIGEN_GROUP_TOL * scale =>
            {
                g.push(i)
            }
            _ => groups.push(vec![i]),
        }
    }
    groups
        .iter()
        .map(|g| {
            let mut seed = DMatrix::zeros(TRACKING_ROWS * g.len(), c.ncols());
            for (s, &k) in g.iter().enumerate() {
                let v = eig.eigenvectors.column(k);
                for vehicle in 0..followers {
                    let rows = c.rows(TRACKING_ROWS * vehicle, TRACKING_ROWS) * v[vehicle];
                    let mut dst = seed.rows_mut(TRACKING_ROWS * s, TRACKING_ROWS);
                    dst += rows;
                }
            }
            closure(&seed, &[&reduced.normal, &reduced.attacked])
        })
        .collect()
}

/// Orthonormal rows spanning the smallest row space that contains `seed` and is closed under
/// right multiplication by every matrix of `modes`.
fn closure(seed: &DMatrix<f64>, modes: &[&DMatrix<f64>]) -> Option<DMatrix<f64>> {
    let n = seed.ncols();
    let mut rows = range_space(&seed.transpose(), CLOSURE_TOL)
        .ok()?
        .transpose();
    loop {
        let r = rows.nrows();
        let mut stacked = DMatrix::zeros(r * (modes.len() + 1), n);
        stacked.rows_mut(0, r).copy_from(&rows);
        for (i, m) in modes.iter().enumerate() {
            stacked.rows_mut(r * (i + 1), r).copy_from(&(&rows * *m));
        }
        let next = range_space(&stacked.transpose(), CLOSURE_TOL)
            .ok()?
            .transpose();
        if next.nrows() == r {
            return Some(next);
        }
        rows = next;
    }
}
