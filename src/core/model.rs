//! Vehicle and leader dynamics (docs/model.md) and their exact zero-order-hold discretisation.

use nalgebra::{Matrix3, Matrix4, Vector3};

/// Continuous-time follower model `dx/dt = A x + B u` with `x = [p, v, a]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleModel {
    /// Engine time constant tau (s).
    pub tau: f64,
}

impl VehicleModel {
    /// Model with engine lag `tau`.
    pub fn new(tau: f64) -> Self {
        Self { tau }
    }

    /// `A = [[0,1,0],[0,0,1],[0,0,-1/tau]]`.
    pub fn a(&self) -> Matrix3<f64> {
        Matrix3::new(0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -1.0 / self.tau)
    }

    /// `B = [0,0,+1/tau]` (the sign the thesis misprints).
    pub fn b(&self) -> Vector3<f64> {
        Vector3::new(0.0, 0.0, 1.0 / self.tau)
    }

    /// Exact ZOH discretisation over `h` seconds.
    pub fn discretise(&self, h: f64) -> Discrete {
        Discrete::zoh(&self.a(), &self.b(), h)
    }
}

/// Discrete step map `x+ = Phi x + Gamma u`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Discrete {
    /// State transition `expm(A h)`.
    pub phi: Matrix3<f64>,
    /// Input map `int_0^h expm(A s) ds B`.
    pub gamma: Vector3<f64>,
}

impl Discrete {
    /// ZOH via the augmented matrix exponential `expm([[A, B], [0, 0]] h)`.
    pub fn zoh(a: &Matrix3<f64>, b: &Vector3<f64>, h: f64) -> Self {
        let mut m = Matrix4::zeros();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&(a * h));
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&(b * h));
        let e = m.exp();
        Self {
            phi: e.fixed_view::<3, 3>(0, 0).into_owned(),
            gamma: e.fixed_view::<3, 1>(0, 3).into_owned(),
        }
    }

    /// One step with input `u` held.
    #[inline]
    pub fn step(&self, x: &Vector3<f64>, u: f64) -> Vector3<f64> {
        self.phi * x + self.gamma * u
    }
}

/// Constant-acceleration propagation over `T`: `[[1,T,T^2/2],[0,1,T],[0,0,1]]`.
pub fn constant_acceleration(t: f64) -> Matrix3<f64> {
    Matrix3::new(1.0, t, 0.5 * t * t, 0.0, 1.0, t, 0.0, 0.0, 1.0)
}

/// One breakpoint of the leader's piecewise-constant acceleration profile.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProfileBreakpoint {
    /// Time from which `accel` applies (s).
    pub t: f64,
    /// Acceleration (m/s^2).
    pub accel: f64,
}

/// Kinematic leader driven by a piecewise-constant acceleration profile.
#[derive(Debug, Clone, PartialEq)]
pub struct LeaderProfile {
    /// Acceleration before the first breakpoint.
    pub initial_accel: f64,
    /// Breakpoints sorted by time.
    pub breakpoints: Vec<ProfileBreakpoint>,
}

/// Times closer than this are the same instant (the control/plant grids are decimal multiples).
pub const TIME_TOLERANCE: f64 = 1e-9;

impl LeaderProfile {
    /// Acceleration in force at time `t` (a breakpoint applies from its own time on).
    pub fn accel_at(&self, t: f64) -> f64 {
        let mut a = self.initial_accel;
        for bp in &self.breakpoints {
            if bp.t <= t + TIME_TOLERANCE {
                a = bp.accel;
            } else {
                break;
            }
        }
        a
    }

    /// Whether a breakpoint takes effect in `(t0, t1]` (both ends with the grid tolerance),
    /// i.e. whether `accel_at` differs somewhere on the plant steps from `t0` to `t1`.
    pub fn changes_within(&self, t0: f64, t1: f64) -> bool {
        self.breakpoints
            .iter()
            .any(|bp| bp.t > t0 + TIME_TOLERANCE && bp.t <= t1 + TIME_TOLERANCE)
    }

    /// Last time at which the acceleration changes (0 if never).
    pub fn last_change(&self) -> f64 {
        self.breakpoints.last().map_or(0.0, |b| b.t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zoh_matches_analytic_solution() {
        // Analytic response of the first-order lag chain to a step u from rest.
        let tau: f64 = 0.54;
        let h = 0.37;
        let d = VehicleModel::new(tau).discretise(h);
        let u = 1.7;
        let x = d.step(&Vector3::zeros(), u);
        let e = (-h / tau).exp();
        let a = u * (1.0 - e);
        let v = u * (h - tau * (1.0 - e));
        let p = u * (h * h / 2.0 - tau * h + tau * tau * (1.0 - e));
        assert!((x[2] - a).abs() < 1e-13, "a {} vs {}", x[2], a);
        assert!((x[1] - v).abs() < 1e-13, "v {} vs {}", x[1], v);
        assert!((x[0] - p).abs() < 1e-13, "p {} vs {}", x[0], p);
        // Free response: acceleration decays, integrates into v and p.
        let x0 = Vector3::new(1.0, 2.0, 3.0);
        let x1 = d.step(&x0, 0.0);
        assert!((x1[2] - 3.0 * e).abs() < 1e-13);
        assert!((x1[1] - (2.0 + 3.0 * tau * (1.0 - e))).abs() < 1e-13);
    }

    #[test]
    fn zoh_composes_over_substeps() {
        let m = VehicleModel::new(0.8);
        let fine = m.discretise(0.001);
        let coarse = m.discretise(0.01);
        let mut x = Vector3::new(0.5, -1.0, 2.0);
        for _ in 0..10 {
            x = fine.step(&x, 0.3);
        }
        let y = coarse.step(&Vector3::new(0.5, -1.0, 2.0), 0.3);
        assert!((x - y).norm() < 1e-12);
    }

    #[test]
    fn profile_is_piecewise_constant() {
        let p = LeaderProfile {
            initial_accel: 0.0,
            breakpoints: vec![
                ProfileBreakpoint {
                    t: 10.0,
                    accel: 2.0,
                },
                ProfileBreakpoint {
                    t: 15.0,
                    accel: 0.0,
                },
            ],
        };
        assert_eq!(p.accel_at(9.999), 0.0);
        assert_eq!(p.accel_at(10.0), 2.0);
        assert_eq!(p.accel_at(14.99), 2.0);
        assert_eq!(p.accel_at(15.0), 0.0);
    }
}
