//! Omni-drive kinematics of a three-wheeled robot (Festo Robotino 3 by default), and SE(2) frame
//! helpers.
//!
//! Conventions (SPEC §7): wheel `i` sits at angle `θ_i` counter-clockwise from the robot's +x
//! axis, at distance `rb` from the centre. For a body velocity `(vx, vy, ω)` in the robot's own
//! frame (m/s, m/s, rad/s), the motor speed of wheel `i` in rpm is
//!
//! `m_i = k · (−sin θ_i · vx + cos θ_i · vy + rb · ω)`, with `k = 60 · gear / (2π · rw)` (rpm per m/s).
//!
//! Poses are `[x, y, θ]` (m, m, rad) with `θ` the yaw of the robot's +x axis in the outer frame.
//! The planar rotations are glam's (`DMat2`, `DVec2`); the 3×3 wheel matrices nalgebra's.

use glam::{DMat2, DVec2};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Geometry of a three-wheeled omni drive: wheel placement, wheel size and gear ratio.
///
/// `Default` is the Festo Robotino 3: wheels at 60°, 180°, 300°, `rb = 0.175 m`,
/// `rw = 0.060 m`, `gear = 32`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OmniDriveGeometry {
    /// Angle of each wheel, counter-clockwise from the robot's +x axis, in radians.
    pub wheel_angles_rad: [f64; 3],
    /// Distance from the robot's centre to each wheel's contact point, in metres.
    pub rb: f64,
    /// Wheel radius, in metres.
    pub rw: f64,
    /// Gear ratio between motor and wheel (motor revolutions per wheel revolution).
    pub gear: f64,
}

impl Default for OmniDriveGeometry {
    fn default() -> Self {
        Self {
            wheel_angles_rad: [60f64.to_radians(), 180f64.to_radians(), 300f64.to_radians()],
            rb: 0.175,
            rw: 0.060,
            gear: 32.0,
        }
    }
}

impl OmniDriveGeometry {
    /// Motor speed in rpm per metre per second of wheel rim speed: `60 · gear / (2π · rw)`.
    pub fn rpm_per_mps(&self) -> f64 {
        60.0 * self.gear / (2.0 * PI * self.rw)
    }

    /// The 3×3 matrix `J` (rpm per (m/s, m/s, rad/s)) with `m = J · [vx, vy, ω]`; row `i` is
    /// `k · [−sin θ_i, cos θ_i, rb]`.
    pub fn forward_matrix(&self) -> Matrix3<f64> {
        let k = self.rpm_per_mps();
        let mut j = Matrix3::zeros();
        for (i, &th) in self.wheel_angles_rad.iter().enumerate() {
            j[(i, 0)] = -k * th.sin();
            j[(i, 1)] = k * th.cos();
            j[(i, 2)] = k * self.rb;
        }
        j
    }

    /// Motor speeds in rpm of the three wheels for the body velocity `(vx, vy, ω)` in the robot's
    /// frame (m/s, m/s, rad/s): `m_i = k · (−sin θ_i · vx + cos θ_i · vy + rb · ω)`.
    pub fn wheel_speeds_from_body(&self, vx: f64, vy: f64, omega: f64) -> [f64; 3] {
        let k = self.rpm_per_mps();
        let mut m = [0.0; 3];
        for (mi, &th) in m.iter_mut().zip(self.wheel_angles_rad.iter()) {
            *mi = k * (-th.sin() * vx + th.cos() * vy + self.rb * omega);
        }
        m
    }

    /// Checks that the geometry is physically meaningful and its wheel matrix invertible.
    pub fn validate(&self) -> Result<(), String> {
        if !self.wheel_angles_rad.iter().all(|a| a.is_finite()) {
            return Err("geometry.wheel_angles_rad must be finite".into());
        }
        for (name, v) in [("rb", self.rb), ("rw", self.rw), ("gear", self.gear)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("geometry.{name} must be finite and > 0, got {v}"));
            }
        }
        if OmniDriveKinematics::invert(&self.forward_matrix()).is_none() {
            return Err("geometry.wheel_angles_rad give a singular wheel matrix".into());
        }
        Ok(())
    }
}

/// Forward and inverse omni-drive kinematics for one geometry, with the inverse wheel matrix
/// computed once at construction.
#[derive(Debug, Clone, PartialEq)]
pub struct OmniDriveKinematics {
    geometry: OmniDriveGeometry,
    forward: Matrix3<f64>,
    inverse: Matrix3<f64>,
}

impl Default for OmniDriveKinematics {
    /// Kinematics of the Robotino 3 geometry.
    fn default() -> Self {
        Self::new(OmniDriveGeometry::default()).expect("the Robotino 3 geometry is valid")
    }
}

impl OmniDriveKinematics {
    /// Builds the kinematics for `geometry`; fails (with the reason) if the geometry is invalid
    /// or its wheel matrix is singular.
    pub fn new(geometry: OmniDriveGeometry) -> Result<Self, String> {
        geometry.validate()?;
        let forward = geometry.forward_matrix();
        let inverse = Self::invert(&forward).ok_or("singular omni-drive wheel matrix")?;
        Ok(Self {
            geometry,
            forward,
            inverse,
        })
    }

    /// Inverse of `j` if it is well conditioned enough to be trusted, else `None`.
    fn invert(j: &Matrix3<f64>) -> Option<Matrix3<f64>> {
        let scale = j.abs().max();
        if !(scale.is_finite() && scale > 0.0) {
            return None;
        }
        // Relative determinant test: a 3×3 matrix with entries of size `scale` has
        // |det| up to ~scale³; far below that it is numerically singular.
        if j.determinant().abs() <= 1e-9 * scale.powi(3) {
            return None;
        }
        j.try_inverse()
    }

    /// The geometry these kinematics were built for.
    pub fn geometry(&self) -> &OmniDriveGeometry {
        &self.geometry
    }

    /// The wheel matrix `J` (rpm per (m/s, m/s, rad/s)), `m = J · [vx, vy, ω]`.
    pub fn forward_matrix(&self) -> &Matrix3<f64> {
        &self.forward
    }

    /// The inverse wheel matrix `J⁻¹`, `[vx, vy, ω] = J⁻¹ · m`.
    pub fn inverse_matrix(&self) -> &Matrix3<f64> {
        &self.inverse
    }

    /// Motor speeds in rpm for the body velocity `(vx, vy, ω)` (m/s, m/s, rad/s) in the robot's frame.
    pub fn wheel_speeds_from_body(&self, vx: f64, vy: f64, omega: f64) -> [f64; 3] {
        let m = self.forward * Vector3::new(vx, vy, omega);
        [m[0], m[1], m[2]]
    }

    /// Body velocity `(vx, vy, ω)` (m/s, m/s, rad/s) in the robot's frame that produces the
    /// given motor speeds in rpm.
    pub fn body_from_wheel_speeds(&self, rpm: [f64; 3]) -> (f64, f64, f64) {
        let b = self.inverse * Vector3::from(rpm);
        (b[0], b[1], b[2])
    }
}

/// Wraps an angle in radians to `(−π, π]`.
pub fn wrap_angle(a: f64) -> f64 {
    if !a.is_finite() || (a > -PI && a <= PI) {
        return a;
    }
    let two_pi = 2.0 * PI;
    // rem_euclid gives [0, 2π); shift so that the result lies in (−π, π].
    let r = (a + PI).rem_euclid(two_pi) - PI;
    if r <= -PI {
        r + two_pi
    } else {
        r
    }
}

/// Rotates a vector given in the robot's frame into the outer (world) frame, for a robot with yaw
/// `theta` (rad).
pub fn robot_to_world(theta: f64, v: [f64; 2]) -> [f64; 2] {
    (DMat2::from_angle(theta) * DVec2::from(v)).into()
}

/// Rotates a vector given in the outer (world) frame into the robot's frame, for a robot with yaw
/// `theta` (rad).
pub fn world_to_robot(theta: f64, v: [f64; 2]) -> [f64; 2] {
    // The inverse of a rotation is its transpose.
    (DMat2::from_angle(theta).transpose() * DVec2::from(v)).into()
}

/// Composes poses: `local` (expressed in the frame of `base`) expressed in `base`'s outer frame.
/// The result's angle is wrapped to `(−π, π]`.
pub fn compose_pose(base: [f64; 3], local: [f64; 3]) -> [f64; 3] {
    let (origin, yaw) = (DVec2::new(base[0], base[1]), base[2]);
    let p = origin + DMat2::from_angle(yaw) * DVec2::new(local[0], local[1]);
    [p.x, p.y, wrap_angle(yaw + local[2])]
}

/// The pose `pose` (in the outer frame) expressed in the frame of `origin` (also in the outer
/// frame), e.g. odometry relative to an episode's start pose. Inverse of [`compose_pose`].
pub fn pose_relative_to(origin: [f64; 3], pose: [f64; 3]) -> [f64; 3] {
    let (at, yaw) = (DVec2::new(origin[0], origin[1]), origin[2]);
    let d = DMat2::from_angle(yaw).transpose() * (DVec2::new(pose[0], pose[1]) - at);
    [d.x, d.y, wrap_angle(pose[2] - yaw)]
}

/// Exact pose change over `dt` seconds for a constant body twist `(vx, vy, ω)` (robot frame):
/// returns `[dx, dy, dθ]` with `(dx, dy)` in the robot's frame at the start of the interval.
pub fn body_displacement(vx: f64, vy: f64, omega: f64, dt: f64) -> [f64; 3] {
    let phi = omega * dt;
    // s = sin(φ)/ω and c = (1 − cos φ)/ω, with series near φ = 0 to avoid cancellation.
    let (s, c) = if phi.abs() < 1e-4 {
        let p2 = phi * phi;
        (dt * (1.0 - p2 / 6.0), dt * phi * (0.5 - p2 / 24.0))
    } else {
        (phi.sin() / omega, (1.0 - phi.cos()) / omega)
    };
    [vx * s - vy * c, vx * c + vy * s, phi]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The rotations as they were written out by hand before glam: glam's must give the same
    /// bits (the transition tests compare runs bit for bit).
    #[test]
    fn glam_rotations_match_the_written_out_formulas_bit_for_bit() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for _ in 0..20_000 {
            let theta: f64 = rng.random_range(-10.0..10.0);
            let v = [rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0)];
            let (s, c) = theta.sin_cos();
            let to_world = [c * v[0] - s * v[1], s * v[0] + c * v[1]];
            let to_robot = [c * v[0] + s * v[1], -s * v[0] + c * v[1]];
            assert_eq!(bits(&robot_to_world(theta, v)), bits(&to_world));
            assert_eq!(bits(&world_to_robot(theta, v)), bits(&to_robot));
            let base = [
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                theta,
            ];
            let local = [v[0], v[1], rng.random_range(-4.0..4.0)];
            let composed = [
                base[0] + to_world[0],
                base[1] + to_world[1],
                wrap_angle(base[2] + local[2]),
            ];
            assert_eq!(bits(&compose_pose(base, local)), bits(&composed));
            let d = [local[0] - base[0], local[1] - base[1]];
            let relative = [c * d[0] + s * d[1], -s * d[0] + c * d[1]];
            let relative = [relative[0], relative[1], wrap_angle(local[2] - base[2])];
            assert_eq!(bits(&pose_relative_to(base, local)), bits(&relative));
        }
    }

    const K: f64 = 60.0 * 32.0 / (2.0 * PI * 0.060); // 5092.958178940651 rpm per m/s
    const S60: f64 = 0.866_025_403_784_438_6; // sin 60°

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn rpm_per_mps_matches_formula() {
        let g = OmniDriveGeometry::default();
        // 60 · 32 / (2π · 0.06) = 1920 / 0.376991... = 5092.958...
        assert!(close(g.rpm_per_mps(), 5_092.958_178_940_651, 1e-9));
        assert!(close(K, 5_092.958_178_940_651, 1e-9));
        assert_eq!(g.wheel_angles_rad[1], PI);
    }

    #[test]
    fn forward_kinematics_by_hand() {
        let g = OmniDriveGeometry::default();
        let kin = OmniDriveKinematics::default();
        // Pure vx = 1 m/s: m = k·(−sin θ_i) = [−0.8660·k, −0·k, +0.8660·k] = [−4410.631, 0, 4410.631].
        let m = g.wheel_speeds_from_body(1.0, 0.0, 0.0);
        assert!(close(m[0], -S60 * K, 1e-9) && close(m[0], -4_410.631_163, 1e-5));
        assert!(close(m[1], 0.0, 1e-9));
        assert!(close(m[2], S60 * K, 1e-9));
        // Pure vy = 1 m/s: m = k·cos θ_i = [0.5·k, −k, 0.5·k] = [2546.48, −5092.96, 2546.48].
        let m = kin.wheel_speeds_from_body(0.0, 1.0, 0.0);
        assert!(close(m[0], 2_546.479_089, 1e-5));
        assert!(close(m[1], -5_092.958_179, 1e-5));
        assert!(close(m[2], 2_546.479_089, 1e-5));
        // Pure ω = 1 rad/s: every wheel k·rb = 891.2677 rpm.
        let m = g.wheel_speeds_from_body(0.0, 0.0, 1.0);
        for mi in m {
            assert!(close(mi, 891.267_681_3, 1e-6));
        }
        // Mixed (0.2, −0.1, 0.5): wheel 0 = k(−0.8660·0.2 + 0.5·(−0.1) + 0.175·0.5)
        //                               = k(−0.173205 − 0.05 + 0.0875) = −0.135705·k = −691.140
        let m = kin.wheel_speeds_from_body(0.2, -0.1, 0.5);
        let by_hand = [
            K * (-S60 * 0.2 + 0.5 * -0.1 + 0.175 * 0.5),
            K * (0.0 * 0.2 - 1.0 * -0.1 + 0.175 * 0.5),
            K * (S60 * 0.2 + 0.5 * -0.1 + 0.175 * 0.5),
        ];
        for i in 0..3 {
            assert!(
                close(m[i], by_hand[i], 1e-9),
                "wheel {i}: {} vs {}",
                m[i],
                by_hand[i]
            );
        }
        assert!(close(m[0], -691.140_301, 1e-5));
        // Method on the geometry and on the kinematics agree.
        let m2 = g.wheel_speeds_from_body(0.2, -0.1, 0.5);
        for i in 0..3 {
            assert!(close(m[i], m2[i], 1e-9));
        }
    }

    #[test]
    fn inverse_matches_closed_form_and_round_trips() {
        let kin = OmniDriveKinematics::default();
        // Closed form for 60/180/300°: vx = (m2 − m0)/(√3 k), vy = (m0 + m2 − 2 m1)/(3k),
        // ω = (m0 + m1 + m2)/(3 k rb).
        let m = [1234.0, -567.0, 89.0];
        let (vx, vy, w) = kin.body_from_wheel_speeds(m);
        assert!(close(vx, (m[2] - m[0]) / (3f64.sqrt() * K), 1e-12));
        assert!(close(vy, (m[0] + m[2] - 2.0 * m[1]) / (3.0 * K), 1e-12));
        assert!(close(w, (m[0] + m[1] + m[2]) / (3.0 * K * 0.175), 1e-12));
        for &(bx, by, bw) in &[
            (1.0, 0.0, 0.0),
            (0.0, -0.4, 0.0),
            (0.3, 0.2, -1.7),
            (-0.5, 0.7, 2.0),
        ] {
            let m = kin.wheel_speeds_from_body(bx, by, bw);
            let (vx, vy, w) = kin.body_from_wheel_speeds(m);
            assert!(close(vx, bx, 1e-12) && close(vy, by, 1e-12) && close(w, bw, 1e-12));
        }
        let prod = kin.forward_matrix() * kin.inverse_matrix();
        assert!((prod - Matrix3::identity()).abs().max() < 1e-12);
    }

    #[test]
    fn singular_and_invalid_geometries_are_rejected() {
        let mut g = OmniDriveGeometry {
            wheel_angles_rad: [0.0, 0.0, 1.0],
            ..Default::default()
        };
        assert!(OmniDriveKinematics::new(g).is_err());
        g = OmniDriveGeometry {
            rw: 0.0,
            ..Default::default()
        };
        assert!(OmniDriveKinematics::new(g).is_err());
        assert!(OmniDriveKinematics::new(OmniDriveGeometry::default()).is_ok());
    }

    #[test]
    fn wrap_angle_range() {
        assert!(close(wrap_angle(0.0), 0.0, 0.0));
        assert!(close(wrap_angle(PI), PI, 1e-15));
        assert!(close(wrap_angle(-PI), PI, 1e-15));
        assert!(close(wrap_angle(3.0 * PI), PI, 1e-12));
        assert!(close(wrap_angle(1.5 * PI), -0.5 * PI, 1e-12));
        assert!(close(wrap_angle(-1.5 * PI), 0.5 * PI, 1e-12));
        assert!(close(wrap_angle(7.0), 7.0 - 2.0 * PI, 1e-12));
        for i in -100..100 {
            let a = i as f64 * 0.37;
            let w = wrap_angle(a);
            assert!(w > -PI && w <= PI, "{a} -> {w}");
            assert!(close(
                (a - w) / (2.0 * PI),
                ((a - w) / (2.0 * PI)).round(),
                1e-9
            ));
        }
    }

    #[test]
    fn frame_transforms() {
        // Robot facing +y (θ = 90°): its forward axis is world +y, its left axis is world −x.
        let th = PI / 2.0;
        let f = robot_to_world(th, [1.0, 0.0]);
        assert!(close(f[0], 0.0, 1e-15) && close(f[1], 1.0, 1e-15));
        let l = robot_to_world(th, [0.0, 1.0]);
        assert!(close(l[0], -1.0, 1e-15) && close(l[1], 0.0, 1e-15));
        // θ = 30°: world (1, 0) in the robot frame is (cos30°, −sin30°).
        let r = world_to_robot(PI / 6.0, [1.0, 0.0]);
        assert!(close(r[0], S60, 1e-15) && close(r[1], -0.5, 1e-15));
        let back = robot_to_world(PI / 6.0, r);
        assert!(close(back[0], 1.0, 1e-15) && close(back[1], 0.0, 1e-15));
        // Pose composition and its inverse.
        let origin = [1.0, 2.0, PI / 2.0];
        let local = [0.5, 0.0, 0.1];
        let p = compose_pose(origin, local);
        assert!(
            close(p[0], 1.0, 1e-12)
                && close(p[1], 2.5, 1e-12)
                && close(p[2], PI / 2.0 + 0.1, 1e-12)
        );
        let q = pose_relative_to(origin, p);
        for i in 0..3 {
            assert!(close(q[i], local[i], 1e-12));
        }
        // Angles wrap across ±π.
        let p = compose_pose([0.0, 0.0, 3.0], [0.0, 0.0, 0.5]);
        assert!(close(p[2], 3.5 - 2.0 * PI, 1e-12));
    }

    #[test]
    fn body_displacement_is_exact_arc() {
        // Constant vx = 0.5 m/s with ω = 1 rad/s for 1 s: a circle of radius 0.5 m.
        let d = body_displacement(0.5, 0.0, 1.0, 1.0);
        assert!(close(d[0], 0.5 * 1f64.sin(), 1e-15));
        assert!(close(d[1], 0.5 * (1.0 - 1f64.cos()), 1e-15));
        assert!(close(d[2], 1.0, 0.0));
        // Tiny rotation uses the series; it must agree with the closed form there.
        for w in [0.99e-4, 1e-6, -3e-5] {
            let dt = 1.0;
            let a = body_displacement(0.3, -0.2, w, dt);
            let (s, c) = ((w * dt).sin() / w, 2.0 * (0.5 * w * dt).sin().powi(2) / w);
            assert!(close(a[0], 0.3 * s + 0.2 * c, 1e-12), "w = {w}");
            assert!(close(a[1], 0.3 * c - 0.2 * s, 1e-12), "w = {w}");
        }
        let z = body_displacement(0.3, -0.2, 0.0, 2.0);
        assert!(close(z[0], 0.6, 1e-15) && close(z[1], -0.4, 1e-15) && z[2] == 0.0);
    }
}
