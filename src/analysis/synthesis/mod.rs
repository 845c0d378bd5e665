//! Gain synthesis for the platoon (thesis 3.38) with SDPs on the continuous-time model.
//!
//! Vehicle: `A(tau) = [[0,1,0],[0,0,1],[0,0,-1/tau]]`, `B(tau) = [0,0,1/tau]'`, output
//! `y = C x`. The control law `u_i = K sum_j w_ij (x_i - x_j - D_ij)` makes the error dynamics
//! block-diagonalisable by the eigenvectors of `H = L + diag(pinning)`, one block
//! `A + lambda B K` per eigenvalue lambda of H. With a common `X >= I` and `Y = K X`:
//!
//! * real lambda: `A X + X A' + lambda (B Y + Y' B') + 2 alpha X <= -margin I`;
//! * complex lambda = a + ib: the Hermitian LMI `M = Mr + i Mi <= 0` with
//!   `Mr = A X + X A' + a (B Y + Y' B') + 2 alpha X`, `Mi = b (B Y - Y' B')`, posed as its real
//!   embedding `[[Mr, -Mi], [Mi, Mr]] <= 0`. The embedding of conj(lambda) is congruent to it
//!   (by `diag(I, -I)`), so one eigenvalue per conjugate pair suffices.
//!
//! The LMI is affine in lambda, so for real spectra the extreme eigenvalues suffice.
//!
//! Gain bound (the `gain_bound` knob, kappa): `X >= I` and `[[kappa^2, Y], [Y', X]] >= 0`.
//! The Schur complement gives `K X K' <= kappa^2`, and `X >= I` gives `|K|^2 = K K' <= K X K'`,
//! so `|K| <= kappa` is guaranteed. The decay LMI is homogeneous in (X, Y), so `X >= I` only
//! fixes the scale; the bound is sufficient, not necessary (conservative by up to cond(X)), so
//! the alpha found is a lower bound on the best decay with `|K| <= kappa`.
//! Without a bound the decay rate grows without limit (gains in the hundreds).
//! (Posed in Y / kappa and W / kappa, which is the same set but keeps clarabel well scaled for
//! small bounds: with kappa^2 in the block it could not certify infeasibility.)
//!
//! Observer (dual LMI on (A, C)): `A' P + P A - C' W' - W C + 2 alpha_o P <= -margin I`,
//! `P >= I`, `[[kappa_o^2 I, W'], [W, P]] >= 0`, `G = P^-1 W`. Then `W' P^-1 W <= kappa_o^2 I`
//! and `P^-2 <= P^-1` give `|G| <= kappa_o`.
//!
//! Heterogeneous platoons: one LMI per (tau, lambda) pair sharing X, Y (and per tau for the
//! observer, sharing P, W). For distinct taus this is a per-block design heuristic: the
//! platoon's error dynamics no longer decouple by eigenvectors of H.
//!
//! Every returned gain has been checked by eigenvalues: a failed check is an error.

mod controller;
mod error;
mod gain;
mod model;
mod observer;
mod signs;
mod spectrum;
mod types;

pub use controller::synthesise_controller;
pub use error::SynthesisError;
pub use model::{
    output_matrix, plf_h, thesis_c, vehicle_a, vehicle_b, THESIS_C, THESIS_G, THESIS_K, THESIS_TAU,
};
pub use observer::synthesise_observer;
pub use signs::{
    check_gain_signs, check_thesis_signs, ControllerReading, ObserverReading, SignReport,
};
pub use spectrum::{closed_loop_eigenvalues, observer_eigenvalues, topology_spectrum};
pub use types::{ControllerGain, Gains, ObserverGain, SynthesisConfig, DEFAULT_GAIN_BOUND};

use nalgebra::DMatrix;

/// Synthesise K and G together.
pub fn synthesise(
    h: &DMatrix<f64>,
    taus: &[f64],
    c: &DMatrix<f64>,
    cfg: &SynthesisConfig,
) -> Result<Gains, SynthesisError> {
    let ctrl = synthesise_controller(h, taus, cfg)?;
    let obs = synthesise_observer(taus, c, cfg)?;
    Ok(Gains {
        k: ctrl.k,
        g: obs.g,
        alpha: ctrl.alpha,
        observer_alpha: obs.observer_alpha,
        gain_bound: ctrl.gain_bound,
        observer_gain_bound: obs.observer_gain_bound,
        k_norm: ctrl.k_norm,
        g_norm: obs.g_norm,
        closed_loop_eigenvalues: ctrl.closed_loop_eigenvalues,
        observer_eigenvalues: obs.observer_eigenvalues,
        solve_ms: ctrl.solve_ms + obs.solve_ms,
        iterations: ctrl.iterations + obs.iterations,
        solves: ctrl.solves + obs.solves,
        rejected_solves: ctrl.rejected_solves + obs.rejected_solves,
    })
}

#[cfg(test)]
mod tests {
    use super::spectrum::{max_re, pbh_defect};
    use super::types::g_to_matrix;
    use super::*;
    use crate::linalg::{complex_eigenvalues, eigenvalues, is_triangular, stack_cols, stack_rows};
    use nalgebra::{Complex, Schur};

    type R<T> = Result<T, Box<dyn std::error::Error>>;

    /// Routh-Hurwitz for a real 3x3 matrix: every eigenvalue has Re < -shift. Independent
    /// of the Schur routines used by the synthesis.
    fn decays_faster_than(m: &DMatrix<f64>, shift: f64) -> bool {
        let s = m + DMatrix::identity(3, 3) * shift;
        let minor = |i: usize, j: usize| s[(i, i)] * s[(j, j)] - s[(i, j)] * s[(j, i)];
        let c2 = -s.trace();
        let c1 = minor(0, 1) + minor(0, 2) + minor(1, 2);
        let c0 = -s.determinant();
        c2 > 0.0 && c0 > 0.0 && c2 * c1 > c0
    }

    /// Max real part of the whole platoon's error dynamics I (x) A + H (x) B K (dense).
    fn platoon_max_re(h: &DMatrix<f64>, tau: f64, k: &[f64; 3]) -> R<f64> {
        let n = h.nrows();
        let a = vehicle_a(tau)?;
        let bk = vehicle_b(tau)? * DMatrix::from_row_slice(1, 3, k);
        let big = DMatrix::<f64>::identity(n, n).kronecker(&a) + h.kronecker(&bk);
        let e = Schur::try_new(big, f64::EPSILON, 10_000)
            .ok_or("schur")?
            .complex_eigenvalues();
        Ok(e.iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max))
    }

    /// bd: path graph among followers, follower 1 pinned to the leader.
    fn bd_h(n: usize) -> DMatrix<f64> {
        let mut h = DMatrix::zeros(n, n);
        for i in 0..n {
            if i > 0 {
                h[(i, i - 1)] = -1.0;
                h[(i, i)] += 1.0;
            }
            if i + 1 < n {
                h[(i, i + 1)] = -1.0;
                h[(i, i)] += 1.0;
            }
        }
        h[(0, 0)] += 1.0;
        h
    }

    /// Directed ring among 3 followers, all pinned: eigenvalues 1 and 2.5 +/- 0.866i.
    fn ring_h() -> DMatrix<f64> {
        DMatrix::from_row_slice(3, 3, &[2.0, 0.0, -1.0, -1.0, 2.0, 0.0, 0.0, -1.0, 2.0])
    }

    fn assert_controller_ok(
        h: &DMatrix<f64>,
        taus: &[f64],
        g: &ControllerGain,
        cfg: &SynthesisConfig,
    ) -> R<()> {
        assert!(g.alpha >= cfg.alpha_min, "alpha {}", g.alpha);
        assert!(
            g.k_norm <= cfg.gain_bound * (1.0 + 1e-6),
            "|K| {}",
            g.k_norm
        );
        assert!(g.max_real_part <= -g.alpha + 1e-6);
        let kbk = DMatrix::from_row_slice(1, 3, &g.k);
        for &tau in taus {
            for l in eigenvalues(h)? {
                if l.im == 0.0 {
                    let m = vehicle_a(tau)? + vehicle_b(tau)? * &kbk * l.re;
                    assert!(
                        decays_faster_than(&m, g.alpha - 1e-5),
                        "tau {tau} lambda {l}"
                    );
                }
            }
            // plf's H is a Jordan block: a dense routine scatters its spectrum, so the
            // whole-platoon check is only meaningful for the other topologies.
            if !is_triangular(h) {
                assert!(platoon_max_re(h, tau, &g.k)? <= -g.alpha + 1e-6);
            }
        }
        Ok(())
    }

    #[test]
    fn thesis_plf_controller_decays_at_alpha() -> R<()> {
        let cfg = SynthesisConfig::default();
        let h = plf_h(6);
        let g = synthesise_controller(&h, &[THESIS_TAU], &cfg)?;
        assert_controller_ok(&h, &[THESIS_TAU], &g, &cfg)?;
        assert!(!g.alpha_capped);
        assert_eq!(g.lambdas, vec![[2.0, 0.0]]);
        assert!(g.solves > 5 && g.iterations > 0);
        Ok(())
    }

    #[test]
    fn bidirectional_real_spectrum() -> R<()> {
        let cfg = SynthesisConfig::default();
        let h = bd_h(6);
        let g = synthesise_controller(&h, &[THESIS_TAU], &cfg)?;
        assert_eq!(g.lambdas.len(), 6);
        assert!(g.lambdas.iter().all(|l| l[1] == 0.0 && l[0] > 0.0));
        assert_controller_ok(&h, &[THESIS_TAU], &g, &cfg)?;
        // A smaller lambda_min makes the design harder than plf's lambda = 2.
        let plf = synthesise_controller(&plf_h(6), &[THESIS_TAU], &cfg)?;
        assert!(g.alpha < plf.alpha);
        Ok(())
    }

    #[test]
    fn complex_spectrum_uses_embedding() -> R<()> {
        let cfg = SynthesisConfig::default();
        let h = ring_h();
        let spec = topology_spectrum(&h)?;
        assert!(spec.iter().any(|l| l.im.abs() > 0.5));
        let g = synthesise_controller(&h, &[THESIS_TAU], &cfg)?;
        assert_controller_ok(&h, &[THESIS_TAU], &g, &cfg)?;
        // Per-block check on the complex eigenvalues, against the dense platoon check above.
        for l in spec {
            let e = closed_loop_eigenvalues(THESIS_TAU, &g.k, l, 1.0)?;
            assert!(max_re(&e) <= -g.alpha + 1e-6);
        }
        Ok(())
    }

    #[test]
    fn embedding_matches_hermitian_eigenvalues() -> R<()> {
        // [[Mr, -Mi], [Mi, Mr]] has the eigenvalues of Mr + i Mi, each twice.
        let mr = DMatrix::from_row_slice(2, 2, &[1.0, 0.3, 0.3, -2.0]);
        let mi = DMatrix::from_row_slice(2, 2, &[0.0, 0.7, -0.7, 0.0]);
        let emb = stack_cols(&stack_rows(&mr, &mi), &stack_rows(&(-&mi), &mr));
        let mut e: Vec<f64> = emb.symmetric_eigenvalues().iter().copied().collect();
        e.sort_by(f64::total_cmp);
        let herm = DMatrix::from_fn(2, 2, |i, j| Complex::new(mr[(i, j)], mi[(i, j)]));
        let mut hz: Vec<f64> = complex_eigenvalues(&herm)?.iter().map(|z| z.re).collect();
        hz.sort_by(f64::total_cmp);
        for (k, v) in e.iter().enumerate() {
            assert!((v - hz[k / 2]).abs() < 1e-9, "{e:?} vs {hz:?}");
        }
        Ok(())
    }

    #[test]
    fn heterogeneous_taus() -> R<()> {
        let cfg = SynthesisConfig::default();
        let taus = [0.4, 0.54, 0.8, 0.54];
        let h = plf_h(4);
        let g = synthesise_controller(&h, &taus, &cfg)?;
        assert_eq!(g.taus, vec![0.4, 0.54, 0.8]);
        assert_controller_ok(&h, &taus, &g, &cfg)?;
        Ok(())
    }

    #[test]
    fn larger_gain_bound_gives_faster_decay() -> R<()> {
        let h = plf_h(6);
        let small = synthesise_controller(&h, &[THESIS_TAU], &SynthesisConfig::default())?;
        let cfg = SynthesisConfig {
            gain_bound: 30.0,
            ..SynthesisConfig::default()
        };
        let big = synthesise_controller(&h, &[THESIS_TAU], &cfg)?;
        assert!(
            big.alpha > small.alpha + 0.1,
            "{} vs {}",
            big.alpha,
            small.alpha
        );
        assert!(big.k_norm > DEFAULT_GAIN_BOUND);
        Ok(())
    }

    #[test]
    fn observer_decays_at_alpha() -> R<()> {
        let cfg = SynthesisConfig::default();
        let c = thesis_c();
        let o = synthesise_observer(&[THESIS_TAU], &c, &cfg)?;
        assert!(o.observer_alpha > 0.1);
        assert!(o.g_norm <= cfg.observer_gain_bound * (1.0 + 1e-6));
        let g = g_to_matrix(&o.g);
        let m = vehicle_a(THESIS_TAU)? - &g * &c;
        assert!(decays_faster_than(&m, o.observer_alpha - 1e-5));
        Ok(())
    }

    #[test]
    fn observer_two_outputs_and_fixed_alpha() -> R<()> {
        let c = DMatrix::from_row_slice(2, 3, &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        let cfg = SynthesisConfig {
            observer_alpha: Some(1.0),
            ..SynthesisConfig::default()
        };
        let o = synthesise_observer(&[THESIS_TAU], &c, &cfg)?;
        assert_eq!(o.g.len(), 2);
        assert_eq!(o.observer_alpha, 1.0);
        assert_eq!(o.solves, 1);
        assert!(o.max_real_part <= -1.0 + 1e-6);
        Ok(())
    }

    #[test]
    fn unobservable_outputs_are_refused() {
        for row in [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]] {
            let c = DMatrix::from_row_slice(1, 3, &row);
            let r = synthesise_observer(&[THESIS_TAU], &c, &SynthesisConfig::default());
            assert!(
                matches!(r, Err(SynthesisError::NotObservable { .. })),
                "{row:?}: {r:?}"
            );
        }
        // Position alone is observable.
        let c = DMatrix::from_row_slice(1, 3, &[1.0, 0.0, 0.0]);
        assert!(synthesise_observer(&[THESIS_TAU], &c, &SynthesisConfig::default()).is_ok());
    }

    #[test]
    fn thesis_c_at_tau_one_is_only_detectable() -> R<()> {
        // C A^2 = [0, 0, 1 - 1/tau]: with tau = 1 the mode -1/tau is unobservable, so an
        // observer decay target beyond 1 is refused and the bisection stops at 1.
        let cfg = SynthesisConfig {
            observer_alpha: Some(1.5),
            ..SynthesisConfig::default()
        };
        let r = synthesise_observer(&[1.0], &thesis_c(), &cfg);
        assert!(
            matches!(r, Err(SynthesisError::NotObservable { re, .. }) if (re + 1.0).abs() < 1e-12),
            "{r:?}"
        );
        let o = synthesise_observer(&[1.0], &thesis_c(), &SynthesisConfig::default())?;
        assert!(o.observer_alpha <= 1.0 && o.observer_alpha > 0.99);
        Ok(())
    }

    #[test]
    fn tiny_gain_bound_is_infeasible() {
        let cfg = SynthesisConfig {
            gain_bound: 1e-3,
            observer_gain_bound: 1e-3,
            ..SynthesisConfig::default()
        };
        let r = synthesise_controller(&plf_h(6), &[THESIS_TAU], &cfg);
        assert!(
            matches!(
                r,
                Err(SynthesisError::Infeasible {
                    what: "controller",
                    ..
                })
            ),
            "{r:?}"
        );
        let r = synthesise_observer(&[THESIS_TAU], &thesis_c(), &cfg);
        assert!(
            matches!(
                r,
                Err(SynthesisError::Infeasible {
                    what: "observer",
                    ..
                })
            ),
            "{r:?}"
        );
    }

    #[test]
    fn unreachable_decay_target_is_infeasible() {
        let cfg = SynthesisConfig {
            alpha: Some(5.0),
            ..SynthesisConfig::default()
        };
        let r = synthesise_controller(&plf_h(6), &[THESIS_TAU], &cfg);
        assert!(matches!(r, Err(SynthesisError::Infeasible { alpha, .. }) if alpha == 5.0));
    }

    #[test]
    fn bad_inputs_are_refused() {
        let cfg = SynthesisConfig::default();
        let unrooted = DMatrix::from_row_slice(2, 2, &[1.0, -1.0, -1.0, 1.0]);
        assert!(matches!(
            synthesise_controller(&unrooted, &[0.5], &cfg),
            Err(SynthesisError::TopologyNotRooted { .. })
        ));
        assert!(matches!(
            synthesise_controller(&plf_h(2), &[0.0], &cfg),
            Err(SynthesisError::InvalidTau(_))
        ));
        assert!(matches!(
            synthesise_controller(&plf_h(2), &[], &cfg),
            Err(SynthesisError::NoVehicles)
        ));
        assert!(matches!(
            synthesise_controller(&DMatrix::zeros(2, 3), &[0.5], &cfg),
            Err(SynthesisError::InvalidTopology(_))
        ));
        assert!(matches!(
            synthesise_observer(&[0.5], &DMatrix::zeros(1, 2), &cfg),
            Err(SynthesisError::InvalidOutput(_))
        ));
        let bad = SynthesisConfig {
            gain_bound: -1.0,
            ..SynthesisConfig::default()
        };
        assert!(matches!(
            synthesise_controller(&plf_h(2), &[0.5], &bad),
            Err(SynthesisError::InvalidConfig(_))
        ));
    }

    #[test]
    fn pbh_detects_uncontrollable_mode() -> R<()> {
        let a = vehicle_a(0.5)?;
        let b_bad = DMatrix::from_column_slice(3, 1, &[1.0, 0.0, 0.0]);
        assert!(pbh_defect(&a, &b_bad, false, 0.0)?.is_some());
        assert!(pbh_defect(&a, &vehicle_b(0.5)?, false, 0.0)?.is_none());
        Ok(())
    }

    #[test]
    fn thesis_signs() -> R<()> {
        let r = check_thesis_signs(6)?;
        let plus = &r.controller[0];
        let minus = &r.controller[1];
        assert!(plus.b_sign > 0.0 && plus.stabilising);
        assert!(!minus.stabilising);
        let good = &r.observer[0];
        assert!(good.stable);
        let mut re: Vec<[f64; 2]> = good.eigenvalues.clone();
        re.sort_by(|a, b| a[0].total_cmp(&b[0]));
        // About -2.41 +/- 0.96i and -0.93.
        assert!((re[0][0] + 2.41).abs() < 0.02 && (re[0][1].abs() - 0.96).abs() < 0.02);
        assert!((re[2][0] + 0.93).abs() < 0.02 && re[2][1] == 0.0);
        let printed = &r.observer[1];
        assert!(!printed.stable);
        assert!(
            (printed.max_real_part - 4.7).abs() < 0.1,
            "{}",
            printed.max_real_part
        );
        Ok(())
    }

    #[test]
    fn complex_eigenvalues_match_real_routine() -> R<()> {
        let m = DMatrix::from_row_slice(3, 3, &[0.0, 1.0, 0.0, 0.0, 0.0, 1.0, -6.0, -5.0, -1.5]);
        let mut a: Vec<Complex<f64>> = eigenvalues(&m)?;
        let mut b = complex_eigenvalues(&m.map(|v| Complex::new(v, 0.0)))?;
        let key = |z: &Complex<f64>| {
            (z.re * 1e6).round() as i64 * 1_000_000 + (z.im * 1e3).round() as i64
        };
        a.sort_by_key(key);
        b.sort_by_key(key);
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).norm() < 1e-9, "{a:?} vs {b:?}");
        }
        Ok(())
    }

    #[test]
    fn gains_serialise() -> R<()> {
        let g = synthesise(
            &plf_h(6),
            &[THESIS_TAU],
            &thesis_c(),
            &SynthesisConfig::default(),
        )?;
        let j = serde_json::to_string(&g)?;
        assert!(j.contains("\"closed_loop_eigenvalues\""));
        assert_eq!(g.g_matrix().shape(), (3, 1));
        assert_eq!(g.k_matrix().shape(), (1, 3));
        Ok(())
    }
}
