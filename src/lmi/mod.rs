//! A small, domain-free LMI layer over clarabel that reads like the math.
//!
//! Variables (scalars, symmetric and full matrices) are scalar decision variables underneath;
//! a [`MatExpr`] is a matrix whose entries are affine in them ([`LinExpr`]), so `A X + X A'`,
//! `B Y`, transposes and block matrices (Schur complements) are built with ordinary methods.
//! Each `expr >= margin I` becomes its own PSD cone (block-diagonal LMIs are much faster as
//! separate cones than as one big cone). clarabel's convention is `s = b - A x` in the cone,
//! with PSD slacks in [`svec`] order (upper triangle by columns, off-diagonals times sqrt 2).
//! Only clarabel's `Solved` counts as feasible: anything else is an error.

mod error;
mod expr;
mod problem;
mod svec;

pub use error::{LmiError, SolveStats, Status};
pub use expr::{LinExpr, MatExpr, MatVar, Scalar, SymVar};
pub use problem::{Problem, Solution, SolveOptions};
pub use svec::{smat, svec, svec_index, svec_len};

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    type R<T> = Result<T, Box<dyn std::error::Error>>;

    fn trace(e: &MatExpr) -> LinExpr {
        (0..e.rows()).fold(LinExpr::default(), |acc, i| acc.plus(e.at(i, i)))
    }

    /// Solve A'P + PA = -Q by Kronecker: (I (x) A' + A' (x) I) vec P = -vec Q.
    fn lyapunov_eq(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<DMatrix<f64>> {
        let n = a.nrows();
        let i = DMatrix::<f64>::identity(n, n);
        let at = a.transpose();
        let big = i.kronecker(&at) + at.kronecker(&i);
        let rhs = -DMatrix::from_column_slice(n * n, 1, q.as_slice());
        let v = big.lu().solve(&rhs)?;
        Some(DMatrix::from_column_slice(n, n, v.as_slice()))
    }

    #[test]
    fn lyapunov_min_trace_matches_equation() -> R<()> {
        let a = DMatrix::from_row_slice(3, 3, &[-1.0, 2.0, 0.0, -0.5, -2.0, 1.0, 0.3, 0.0, -3.0]);
        let mut p = Problem::new();
        let pv = p.symmetric(3);
        let px = pv.expr();
        p.nsd(&MatExpr::lyapunov(&a.transpose(), &px)?, 1.0)?;
        p.psd(&px, 0.0)?;
        p.minimize(trace(&px))?;
        let sol = p.solve()?;
        let pl = lyapunov_eq(&a, &DMatrix::identity(3, 3)).ok_or("singular")?;
        let ps = sol.sym(&pv)?;
        assert!((ps.trace() - pl.trace()).abs() < 1e-5 * (1.0 + pl.trace()));
        assert!((&ps - &pl).amax() < 1e-4, "P {ps} vs {pl}");
        assert!((sol.objective - pl.trace()).abs() < 1e-5 * (1.0 + pl.trace()));
        assert!(sol.stats.iterations > 0);
        Ok(())
    }

    #[test]
    fn schur_complement_bound() -> R<()> {
        let m = DMatrix::from_row_slice(3, 3, &[4.0, 1.0, 0.5, 1.0, 3.0, -0.2, 0.5, -0.2, 2.0]);
        let bv = DMatrix::from_column_slice(3, 1, &[1.0, -2.0, 0.7]);
        let mut p = Problem::new();
        let t = p.scalar();
        let bm = MatExpr::constant(&bv);
        let lmi = MatExpr::block2(
            &MatExpr::scalar(t),
            &bm.transpose(),
            &bm,
            &MatExpr::constant(&m),
        )?;
        p.psd(&lmi, 0.0)?;
        p.minimize(t)?;
        let sol = p.solve()?;
        let minv = m.clone().try_inverse().ok_or("singular")?;
        let exact = (bv.transpose() * minv * &bv)[(0, 0)];
        assert!(
            (sol.value(t)? - exact).abs() < 1e-6,
            "{} vs {exact}",
            sol.value(t)?
        );
        Ok(())
    }

    #[test]
    fn max_eigenvalue_checks_svec_orientation() -> R<()> {
        // Distinct off-diagonals: a wrong triangle order would give another matrix's eigenvalue.
        let m = DMatrix::from_row_slice(3, 3, &[1.0, 2.0, -3.0, 2.0, 0.5, 0.25, -3.0, 0.25, -1.0]);
        let mut p = Problem::new();
        let t = p.scalar();
        let lmi = MatExpr::constant_times(&DMatrix::identity(3, 3), &t.expr())
            .sub(&MatExpr::constant(&m))?;
        p.psd(&lmi, 0.0)?;
        p.minimize(t)?;
        let sol = p.solve()?;
        let lmax = m.symmetric_eigenvalues().max();
        assert!((sol.value(t)? - lmax).abs() < 1e-6);
        Ok(())
    }

    #[test]
    fn contradictory_lmis_are_infeasible() -> R<()> {
        let mut p = Problem::new();
        let x = p.symmetric(2).expr();
        p.psd(&x, 1.0)?;
        p.nsd(&x, 1.0)?;
        assert!(matches!(p.solve(), Err(LmiError::Infeasible { .. })));
        Ok(())
    }

    #[test]
    fn unstable_lyapunov_is_infeasible() -> R<()> {
        let a = DMatrix::from_row_slice(2, 2, &[0.5, 1.0, 0.0, -1.0]);
        let mut p = Problem::new();
        let px = p.symmetric(2).expr();
        p.psd(&px, 1.0)?;
        p.nsd(&MatExpr::lyapunov(&a.transpose(), &px)?, 0.0)?;
        let r = p.solve();
        assert!(matches!(r, Err(LmiError::Infeasible { .. })), "{r:?}");
        Ok(())
    }

    #[test]
    fn svec_round_trip_and_order() -> R<()> {
        let m = DMatrix::from_row_slice(3, 3, &[1.0, 2.0, 4.0, 2.0, 3.0, 5.0, 4.0, 5.0, 6.0]);
        let v = svec(&m)?;
        let s2 = std::f64::consts::SQRT_2;
        let want = [1.0, 2.0 * s2, 3.0, 4.0 * s2, 5.0 * s2, 6.0];
        for (a, b) in v.iter().zip(want) {
            assert!((a - b).abs() < 1e-15);
        }
        assert!((smat(&v, 3)? - &m).amax() < 1e-15);
        assert_eq!(svec_index(1, 2), 4);
        assert_eq!(svec_index(2, 1), 4);
        assert!(smat(&v, 2).is_err());
        Ok(())
    }

    #[test]
    fn symmetric_variable_round_trip() -> R<()> {
        // Pin every entry of X with scalar equalities and read it back.
        let m = DMatrix::from_row_slice(3, 3, &[5.0, 1.0, 2.0, 1.0, 6.0, 3.0, 2.0, 3.0, 7.0]);
        let mut p = Problem::new();
        let xv = p.symmetric(3);
        let x = xv.expr();
        for j in 0..3 {
            for i in 0..=j {
                let e = x.entry(i, j).ok_or("entry")?.clone();
                p.scalar_eq(e, m[(i, j)])?;
            }
        }
        p.psd(&x, 0.0)?;
        let sol = p.solve()?;
        assert!((sol.sym(&xv)? - &m).amax() < 1e-7);
        Ok(())
    }

    #[test]
    fn shape_and_symmetry_errors() -> R<()> {
        let mut p = Problem::new();
        let y = p.matrix(1, 3).expr();
        assert!(matches!(y.add(&y.transpose()), Err(LmiError::Shape { .. })));
        assert!(matches!(p.psd(&y, 0.0), Err(LmiError::NotSquare { .. })));
        let b = DMatrix::from_column_slice(3, 1, &[0.0, 0.0, 1.0]);
        let by = y.premul(&b)?;
        assert!(matches!(
            p.psd(&by, 0.0),
            Err(LmiError::NotSymmetric { .. })
        ));
        assert!(p.psd(&by.plus_transpose()?, 0.0).is_ok());
        let mut other = Problem::new();
        assert!(matches!(
            other.psd(&by.plus_transpose()?, 0.0),
            Err(LmiError::ForeignVariable { .. })
        ));
        assert!(matches!(Problem::new().solve(), Err(LmiError::Empty)));
        Ok(())
    }
}
