//! Simulated Robotino 3: wheel-speed commands through a ramping motor controller, first-order
//! motor lag and wheel slip, exact SE(2) integration in small substeps, and noisy odometry.
//!
//! Signal chain of one wheel (all speeds are motor speeds in rpm):
//!
//! 1. **Command**: the action's entry, clamped to `±motor_limit_rpm`, held until the next
//!    [`Plant::apply`].
//! 2. **Optional body ramp** ([`RobotinoSimConfig::body_ramp`], off by default): the command's
//!    body velocity is ramped per axis (vx, vy, ω) with an acceleration limit, then turned back
//!    into wheel speeds (clamped to the motor limit). This is what the Robotino 3's drive daemon
//!    does to commands sent as body velocities (`POST /data/omnidrive`, the hardware bridge's
//!    path).
//! 3. **Set point**: at every period of the robot's motor controller (`controller_hz`, 50 Hz on
//!    the Robotino) the set point moves toward the (ramped) command by at most
//!    `accel_limit_rpm_per_s / controller_hz`. Each wheel is ramped independently, as each motor
//!    has its own controller (unless `ramp_keeps_direction`).
//! 4. **Motor speed**: follows the set point with a first-order lag of time constant
//!    `motor_time_constant_s` (integrated exactly: the set point is constant between controller
//!    periods).
//! 5. **Slip**: the speed the floor sees is the motor speed times `(1 + ε)`,
//!    `ε ~ N(0, wheel_speed_noise_rel²)`, redrawn per wheel at every controller period (once per
//!    tick at the default `control_hz = 50`). At steady state its std is that fraction of the
//!    command. The encoders see the motor speed, not the slip.
//!
//! The body twist from the three floor speeds (inverse kinematics) moves the true pose in the
//! world frame; each substep integrates the twist exactly as a constant-twist arc, so rotating
//! while translating is handled correctly.
//!
//! Observation `[x, y, θ, vx, vy, ω]`, as the Robotino's odometry reports it: the pose in the
//! frame of the episode's start pose (`θ` wrapped to `(−π, π]`), plus Gaussian noise redrawn at
//! every reading, and the body velocity in the robot's own frame computed from the encoder
//! (motor) speeds. The noise-free true pose is [`RobotinoSim::true_pose`].

use super::kinematics::{
    body_displacement, robot_to_world, wrap_angle, OmniDriveGeometry, OmniDriveKinematics,
};
use crate::plant::{Plant, PlantError, PlantSpec};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// Configuration of [`RobotinoSim`]. Missing fields take their defaults; unknown fields are
/// rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotinoSimConfig {
    /// Drive geometry. Default: Robotino 3 (wheels at 60°, 180°, 300°, `rb` 0.175 m,
    /// `rw` 0.060 m, gear 32).
    pub geometry: OmniDriveGeometry,
    /// Plant control rate in Hz; one [`Plant::tick`] advances `1 / control_hz` seconds.
    /// Default 50.
    pub control_hz: f64,
    /// Rate in Hz of the robot's own motor controller, which ramps the set points (and at
    /// which wheel slip is redrawn). Default 50 (the Robotino's controller rate).
    pub controller_hz: f64,
    /// Motor speed limit in rpm; commands are clamped to `±motor_limit_rpm`, and it is the
    /// action box. Default 3000.
    pub motor_limit_rpm: f64,
    /// Acceleration limit of each wheel's set-point ramp in rpm/s (`inf` disables it).
    /// Default 12000 (0 → 3000 rpm in 0.25 s, ≈ 2.7 m/s² forward), the default motor
    /// acceleration limit the Robotino 3's I/O daemon sets in the motor controllers.
    pub accel_limit_rpm_per_s: f64,
    /// Whether the set-point ramp keeps the direction of the wheel-speed change: if true, the
    /// wheel with the largest remaining change moves by the full step and the others in
    /// proportion, so all arrive together and the body velocity keeps its direction while
    /// ramping; if false, each wheel's ramp is limited independently (a sideways start or
    /// stop then also turns the robot a little). Default false.
    pub ramp_keeps_direction: bool,
    /// Body-velocity ramp ahead of the wheel ramp; `None` (default) disables it. The Robotino 3
    /// drive daemon ramps `/data/omnidrive` commands this way (its defaults: 0.2 m/s² and
    /// 90°/s²), so enable it to mimic the hardware bridge's path.
    pub body_ramp: Option<BodyRampConfig>,
    /// Time constant in seconds of the first-order lag from set point to motor speed
    /// (0 disables it). Default 0.05.
    pub motor_time_constant_s: f64,
    /// Standard deviation of the multiplicative wheel slip, as a fraction of the wheel speed
    /// (dimensionless; 0.01 = 1 %), redrawn per wheel every controller period. Default 0.01.
    pub wheel_speed_noise_rel: f64,
    /// Standard deviation in metres of the odometry noise on x and on y, per reading.
    /// Default 0.001.
    pub odometry_xy_noise_m: f64,
    /// Standard deviation in radians of the odometry noise on θ, per reading. Default 0.002.
    pub odometry_theta_noise_rad: f64,
    /// Longest integration substep in seconds; each tick is split into equal substeps no
    /// longer than this. Default 0.001.
    pub substep_s: f64,
}

impl Default for RobotinoSimConfig {
    fn default() -> Self {
        Self {
            geometry: OmniDriveGeometry::default(),
            control_hz: 50.0,
            controller_hz: 50.0,
            motor_limit_rpm: 3000.0,
            accel_limit_rpm_per_s: 12_000.0,
            ramp_keeps_direction: false,
            body_ramp: None,
            motor_time_constant_s: 0.05,
            wheel_speed_noise_rel: 0.01,
            odometry_xy_noise_m: 0.001,
            odometry_theta_noise_rad: 0.002,
            substep_s: 0.001,
        }
    }
}

/// Per-axis acceleration limits of the optional body-velocity ramp (see
/// [`RobotinoSimConfig::body_ramp`]). `Default` is the Robotino 3 drive daemon's default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BodyRampConfig {
    /// Acceleration limit of `vx` and, separately, of `vy` in m/s² (`inf` disables it).
    /// Default 0.2.
    pub linear_accel_mps2: f64,
    /// Acceleration limit of `ω` in rad/s² (`inf` disables it). Default π/2 (90°/s²).
    pub angular_accel_radps2: f64,
}

impl Default for BodyRampConfig {
    fn default() -> Self {
        Self {
            linear_accel_mps2: 0.2,
            angular_accel_radps2: std::f64::consts::FRAC_PI_2,
        }
    }
}

impl RobotinoSimConfig {
    /// This configuration with all noise (wheel slip and odometry) set to zero: a deterministic
    /// simulator.
    pub fn without_noise(mut self) -> Self {
        self.wheel_speed_noise_rel = 0.0;
        self.odometry_xy_noise_m = 0.0;
        self.odometry_theta_noise_rad = 0.0;
        self
    }

    /// Checks every field's range; the error names the offending field.
    pub fn validate(&self) -> Result<(), String> {
        self.geometry.validate()?;
        let positive_finite = [
            ("control_hz", self.control_hz),
            ("controller_hz", self.controller_hz),
            ("motor_limit_rpm", self.motor_limit_rpm),
            ("substep_s", self.substep_s),
        ];
        for (name, v) in positive_finite {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be finite and > 0, got {v}"));
            }
        }
        if self.accel_limit_rpm_per_s.is_nan() || self.accel_limit_rpm_per_s <= 0.0 {
            return Err(format!(
                "accel_limit_rpm_per_s must be > 0 (inf to disable), got {}",
                self.accel_limit_rpm_per_s
            ));
        }
        if let Some(b) = &self.body_ramp {
            for (name, v) in [
                ("body_ramp.linear_accel_mps2", b.linear_accel_mps2),
                ("body_ramp.angular_accel_radps2", b.angular_accel_radps2),
            ] {
                if v.is_nan() || v <= 0.0 {
                    return Err(format!("{name} must be > 0 (inf to disable), got {v}"));
                }
            }
        }
        let non_negative_finite = [
            ("motor_time_constant_s", self.motor_time_constant_s),
            ("wheel_speed_noise_rel", self.wheel_speed_noise_rel),
            ("odometry_xy_noise_m", self.odometry_xy_noise_m),
            ("odometry_theta_noise_rad", self.odometry_theta_noise_rad),
        ];
        for (name, v) in non_negative_finite {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        let substeps = (1.0 / self.control_hz / self.substep_s).ceil();
        if substeps > 1e6 {
            return Err(format!(
                "substep_s = {} gives {substeps} substeps per tick at control_hz = {}; at most 1e6",
                self.substep_s, self.control_hz
            ));
        }
        Ok(())
    }
}

/// Simulated Robotino 3 behind the [`Plant`] trait. Action: the three motor speed set points in
/// rpm; observation: `[x, y, θ, vx, vy, ω]` (see the module documentation).
#[derive(Debug, Clone)]
pub struct RobotinoSim {
    config: RobotinoSimConfig,
    kin: OmniDriveKinematics,
    spec: PlantSpec,
    rng: ChaCha8Rng,
    /// Substeps per tick and their length in seconds.
    substeps: u64,
    dt_sub: f64,
    /// `exp(−dt_sub/τ)` and the mean-over-substep factor `τ/dt_sub · (1 − exp(−dt_sub/τ))`.
    lag_keep: f64,
    lag_mean: f64,
    /// Set-point change allowed per controller period, rpm.
    ramp_step: f64,
    /// Body set-point change allowed per controller period (m/s, m/s, rad/s), if ramped.
    body_step: Option<[f64; 3]>,
    /// Ramped body set point `[vx, vy, ω]` (only used with a body ramp).
    body_set_point: [f64; 3],
    /// True pose `[x, y, θ]` in the episode's start frame.
    pose: [f64; 3],
    command: [f64; 3],
    set_point: [f64; 3],
    wheel: [f64; 3],
    slip: [f64; 3],
    /// Substeps and controller periods since the last reset.
    substep_count: u64,
    controller_steps: u64,
}

impl RobotinoSim {
    /// A simulator at rest at the origin, its noise drawn from `ChaCha8Rng::seed_from_u64(seed)`.
    /// Fails with [`PlantError::Backend`] naming the field if the configuration is invalid.
    pub fn new(config: RobotinoSimConfig, seed: u64) -> Result<Self, PlantError> {
        config
            .validate()
            .map_err(|e| PlantError::Backend(format!("invalid robotino sim config: {e}")))?;
        let kin = OmniDriveKinematics::new(config.geometry)
            .map_err(|e| PlantError::Backend(format!("invalid robotino sim config: {e}")))?;
        let tick = 1.0 / config.control_hz;
        let substeps = ((tick / config.substep_s) * (1.0 - 1e-12)).ceil().max(1.0) as u64;
        let dt_sub = tick / substeps as f64;
        let tau = config.motor_time_constant_s;
        let (lag_keep, lag_mean) = if tau > 0.0 {
            let keep = (-dt_sub / tau).exp();
            // −expm1(−x) = 1 − e^{−x} without cancellation for small x.
            (keep, tau / dt_sub * -(-dt_sub / tau).exp_m1())
        } else {
            (0.0, 0.0)
        };
        let spec = super::robotino_spec(config.motor_limit_rpm, tick, false);
        let ramp_step = config.accel_limit_rpm_per_s / config.controller_hz;
        let body_step = config.body_ramp.map(|b| {
            let (lin, ang) = (b.linear_accel_mps2, b.angular_accel_radps2);
            [lin, lin, ang].map(|a| a / config.controller_hz)
        });
        let mut sim = Self {
            config,
            kin,
            spec,
            rng: ChaCha8Rng::seed_from_u64(seed),
            substeps,
            dt_sub,
            lag_keep,
            lag_mean,
            ramp_step,
            body_step,
            body_set_point: [0.0; 3],
            pose: [0.0; 3],
            command: [0.0; 3],
            set_point: [0.0; 3],
            wheel: [0.0; 3],
            slip: [1.0; 3],
            substep_count: 0,
            controller_steps: 0,
        };
        sim.rest_at_origin();
        Ok(sim)
    }

    /// Restarts the noise stream from `seed` (does not move the robot).
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// The configuration this simulator was built with.
    pub fn config(&self) -> &RobotinoSimConfig {
        &self.config
    }

    /// The drive kinematics (geometry and inverse wheel matrix) the simulator uses.
    pub fn kinematics(&self) -> &OmniDriveKinematics {
        &self.kin
    }

    /// True pose `[x, y, θ]` (m, m, rad, θ in `(−π, π]`) in the frame of the episode's start
    /// pose, without odometry noise.
    pub fn true_pose(&self) -> [f64; 3] {
        self.pose
    }

    /// True body velocity `[vx, vy, ω]` (m/s, m/s, rad/s, robot frame) at the current instant,
    /// including the current wheel slip.
    pub fn true_body_velocity(&self) -> [f64; 3] {
        let floor = [0, 1, 2].map(|i| self.wheel[i] * self.slip[i]);
        let (vx, vy, w) = self.kin.body_from_wheel_speeds(floor);
        [vx, vy, w]
    }

    /// Current motor speeds in rpm (what the encoders measure).
    pub fn wheel_speeds(&self) -> [f64; 3] {
        self.wheel
    }

    /// Current ramped set points in rpm.
    pub fn set_points(&self) -> [f64; 3] {
        self.set_point
    }

    /// The command in rpm currently held (the last applied action, clamped).
    pub fn command(&self) -> [f64; 3] {
        self.command
    }

    /// Simulated time in seconds since the last reset.
    pub fn elapsed_seconds(&self) -> f64 {
        self.substep_count as f64 * self.dt_sub
    }

    fn rest_at_origin(&mut self) {
        self.pose = [0.0; 3];
        self.command = [0.0; 3];
        self.set_point = [0.0; 3];
        self.body_set_point = [0.0; 3];
        self.wheel = [0.0; 3];
        self.slip = [1.0; 3];
        self.substep_count = 0;
        self.controller_steps = 0;
    }

    /// One period of the robot's motor controller: new slip, set points ramped toward the command.
    fn controller_step(&mut self) {
        let sigma = self.config.wheel_speed_noise_rel;
        if sigma > 0.0 {
            for s in self.slip.iter_mut() {
                let z: f64 = self.rng.sample(StandardNormal);
                *s = 1.0 + sigma * z;
            }
        }
        let target = match self.body_step {
            None => self.command,
            Some(step) => {
                let (vx, vy, w) = self.kin.body_from_wheel_speeds(self.command);
                for ((b, c), st) in self.body_set_point.iter_mut().zip([vx, vy, w]).zip(step) {
                    *b += (c - *b).clamp(-st, st);
                }
                let [bx, by, bw] = self.body_set_point;
                let lim = self.config.motor_limit_rpm;
                self.kin
                    .wheel_speeds_from_body(bx, by, bw)
                    .map(|m| m.clamp(-lim, lim))
            }
        };
        let diff = [0, 1, 2].map(|i| target[i] - self.set_point[i]);
        if self.config.ramp_keeps_direction {
            let largest = diff.iter().fold(0.0f64, |m, d| m.max(d.abs()));
            let scale = if largest > self.ramp_step {
                self.ramp_step / largest
            } else {
                1.0
            };
            for (sp, d) in self.set_point.iter_mut().zip(diff) {
                *sp += d * scale;
            }
        } else {
            for (sp, d) in self.set_point.iter_mut().zip(diff) {
                *sp += d.clamp(-self.ramp_step, self.ramp_step);
            }
        }
        self.controller_steps += 1;
    }

    fn substep(&mut self) {
        let t0 = self.substep_count as f64 * self.dt_sub;
        // Controller periods start at k / controller_hz; run every one due by t0 (tolerance for
        // rounding of t0).
        while (self.controller_steps as f64) <= t0 * self.config.controller_hz + 1e-9 {
            self.controller_step();
        }
        let mut floor_mean = [0.0; 3];
        for (i, fm) in floor_mean.iter_mut().enumerate() {
            let sp = self.set_point[i];
            let w0 = self.wheel[i];
            // Exact first-order response to a constant set point: end value and mean value.
            let mean = sp + (w0 - sp) * self.lag_mean;
            self.wheel[i] = sp + (w0 - sp) * self.lag_keep;
            *fm = mean * self.slip[i];
        }
        let (vx, vy, w) = self.kin.body_from_wheel_speeds(floor_mean);
        let d = body_displacement(vx, vy, w, self.dt_sub);
        let dw = robot_to_world(self.pose[2], [d[0], d[1]]);
        self.pose[0] += dw[0];
        self.pose[1] += dw[1];
        self.pose[2] = wrap_angle(self.pose[2] + d[2]);
        self.substep_count += 1;
    }
}

impl Plant for RobotinoSim {
    fn spec(&self) -> &PlantSpec {
        &self.spec
    }

    /// Teleports the robot to rest at the origin: zero pose, command, set points and wheel
    /// speeds. The noise stream continues (use [`RobotinoSim::reseed`] to restart it).
    fn reset(&mut self) -> Result<(), PlantError> {
        self.rest_at_origin();
        Ok(())
    }

    /// Holds the three motor speeds in rpm (clamped to `±motor_limit_rpm`) as the command.
    fn apply(&mut self, action: &[f64]) -> Result<(), PlantError> {
        self.command = super::checked_wheel_speeds(action, self.config.motor_limit_rpm)?;
        Ok(())
    }

    fn tick(&mut self) -> Result<(), PlantError> {
        for _ in 0..self.substeps {
            self.substep();
        }
        Ok(())
    }

    /// Writes the true pose and the true body velocity (slip included).
    fn ground_truth(&mut self, out: &mut [f64]) -> Result<(), PlantError> {
        if out.len() != 6 {
            return Err(PlantError::Backend(format!(
                "robotino observation buffer must have length 6, got {}",
                out.len()
            )));
        }
        out[..3].copy_from_slice(&self.pose);
        out[3..].copy_from_slice(&self.true_body_velocity());
        Ok(())
    }

    /// Writes `[x, y, θ, vx, vy, ω]`: the noisy odometry pose and the encoder body velocity.
    fn observe(&mut self, out: &mut [f64]) -> Result<(), PlantError> {
        if out.len() != 6 {
            return Err(PlantError::Backend(format!(
                "robotino observation buffer must have length 6, got {}",
                out.len()
            )));
        }
        let sxy = self.config.odometry_xy_noise_m;
        let sth = self.config.odometry_theta_noise_rad;
        let mut noise = [0.0; 3];
        for (n, s) in noise.iter_mut().zip([sxy, sxy, sth]) {
            if s > 0.0 {
                let z: f64 = self.rng.sample(StandardNormal);
                *n = s * z;
            }
        }
        out[0] = self.pose[0] + noise[0];
        out[1] = self.pose[1] + noise[1];
        out[2] = wrap_angle(self.pose[2] + noise[2]);
        let (vx, vy, w) = self.kin.body_from_wheel_speeds(self.wheel);
        out[3] = vx;
        out[4] = vy;
        out[5] = w;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn quiet() -> RobotinoSimConfig {
        RobotinoSimConfig::default().without_noise()
    }

    fn drive(sim: &mut RobotinoSim, cmd: [f64; 3], seconds: f64) {
        sim.apply(&cmd).unwrap();
        let n = (seconds * sim.config().control_hz).round() as usize;
        for _ in 0..n {
            sim.tick().unwrap();
        }
    }

    /// Time lost by the 50 Hz set-point ramp from 0 to `target` rpm (or back), in seconds:
    /// `Σ_k (1/f) · (1 − min(k·step, target)/target)` with the k-th step at the start of the
    /// k-th period.
    fn ramp_deficit(target: f64, step: f64, hz: f64) -> f64 {
        let mut d = 0.0;
        let mut k = 1.0;
        while k * step < target {
            d += (1.0 - k * step / target) / hz;
            k += 1.0;
        }
        d
    }

    #[test]
    fn spec_and_defaults() {
        let sim = RobotinoSim::new(RobotinoSimConfig::default(), 1).unwrap();
        let s = sim.spec();
        assert_eq!((s.state_dim, s.action_dim), (6, 3));
        assert_eq!(s.action_lo, vec![-3000.0; 3]);
        assert_eq!(s.action_hi, vec![3000.0; 3]);
        assert!((s.tick_seconds - 0.02).abs() < 1e-15);
        assert_eq!(s.state_names, ["x", "y", "theta", "vx", "vy", "omega"]);
        assert_eq!(sim.substeps, 20);
        let c = sim.config();
        assert_eq!(c.wheel_speed_noise_rel, 0.01);
        assert_eq!(c.odometry_xy_noise_m, 0.001);
        assert_eq!(c.odometry_theta_noise_rad, 0.002);
    }

    #[test]
    fn config_serde_defaults_and_unknown_fields() {
        let c: RobotinoSimConfig =
            toml::from_str("control_hz = 100.0\n[geometry]\nrb = 0.2\n").unwrap();
        assert_eq!(c.control_hz, 100.0);
        assert_eq!(c.geometry.rb, 0.2);
        assert_eq!(c.geometry.rw, 0.060);
        assert_eq!(c.motor_limit_rpm, 3000.0);
        assert!(toml::from_str::<RobotinoSimConfig>("control_hzz = 100.0").is_err());
        assert!(toml::from_str::<RobotinoSimConfig>("[geometry]\nradius = 1.0").is_err());
        let d = RobotinoSimConfig::default();
        let back: RobotinoSimConfig = toml::from_str(&toml::to_string(&d).unwrap()).unwrap();
        assert_eq!(back, d);
    }

    #[test]
    fn invalid_config_is_rejected() {
        for bad in [
            RobotinoSimConfig {
                control_hz: 0.0,
                ..Default::default()
            },
            RobotinoSimConfig {
                substep_s: -1.0,
                ..Default::default()
            },
            RobotinoSimConfig {
                motor_time_constant_s: f64::NAN,
                ..Default::default()
            },
            RobotinoSimConfig {
                accel_limit_rpm_per_s: 0.0,
                ..Default::default()
            },
            RobotinoSimConfig {
                odometry_xy_noise_m: -0.1,
                ..Default::default()
            },
        ] {
            assert!(matches!(
                RobotinoSim::new(bad, 0),
                Err(PlantError::Backend(_))
            ));
        }
        let unlimited = RobotinoSimConfig {
            accel_limit_rpm_per_s: f64::INFINITY,
            ..Default::default()
        };
        assert!(RobotinoSim::new(unlimited, 0).is_ok());
    }

    #[test]
    fn apply_validates_and_clamps() {
        let mut sim = RobotinoSim::new(quiet(), 0).unwrap();
        match sim.apply(&[1.0, 2.0]) {
            Err(PlantError::InvalidAction(m)) => {
                assert!(m.contains("3 wheel speeds") && m.contains('2'))
            }
            other => panic!("expected InvalidAction, got {other:?}"),
        }
        match sim.apply(&[1.0, f64::NAN, 0.0]) {
            Err(PlantError::InvalidAction(m)) => assert!(m.contains("wheel speed 1")),
            other => panic!("expected InvalidAction, got {other:?}"),
        }
        assert!(sim.apply(&[f64::INFINITY, 0.0, 0.0]).is_err());
        assert_eq!(
            sim.command(),
            [0.0; 3],
            "a rejected action must not change the command"
        );
        sim.apply(&[5000.0, -5000.0, 10.0]).unwrap();
        assert_eq!(sim.command(), [3000.0, -3000.0, 10.0]);
        let mut safe = [7.0; 3];
        sim.safe_action(&mut safe);
        assert_eq!(safe, [0.0; 3]);
        let mut short = [0.0; 5];
        assert!(sim.observe(&mut short).is_err());
    }

    #[test]
    fn forward_drive_moves_along_x_with_expected_delay() {
        let mut sim = RobotinoSim::new(quiet(), 0).unwrap();
        let v = 0.5;
        let cmd = sim.kinematics().wheel_speeds_from_body(v, 0.0, 0.0);
        drive(&mut sim, cmd, 2.0);
        let p = sim.true_pose();
        let cfg = sim.config();
        let ramp = ramp_deficit(
            cmd[2],
            cfg.accel_limit_rpm_per_s / cfg.controller_hz,
            cfg.controller_hz,
        );
        let expected = v * (2.0 - ramp - cfg.motor_time_constant_s);
        assert!(
            (p[0] - expected).abs() < 1e-9,
            "x = {} expected {expected}",
            p[0]
        );
        // Roughly v·(2 s − ramp/2 − lag): the ramp to 2205 rpm takes 0.18 s.
        assert!((p[0] - v * (2.0 - 0.09 - 0.05)).abs() < 0.01);
        assert!(
            p[1].abs() < 1e-9 && p[2].abs() < 1e-12,
            "y = {}, θ = {}",
            p[1],
            p[2]
        );
        let mut obs = [0.0; 6];
        sim.observe(&mut obs).unwrap();
        assert_eq!(&obs[..3], &p[..]);
        assert!((obs[3] - v).abs() < 1e-9 && obs[4].abs() < 1e-9 && obs[5].abs() < 1e-9);
    }

    #[test]
    fn pure_rotation_turns_in_place() {
        let mut sim = RobotinoSim::new(quiet(), 0).unwrap();
        let w = 1.0;
        let cmd = sim.kinematics().wheel_speeds_from_body(0.0, 0.0, w);
        assert!((cmd[0] - 891.2677).abs() < 1e-3);
        drive(&mut sim, cmd, 2.0);
        let p = sim.true_pose();
        let ramp = ramp_deficit(cmd[0], 12_000.0 / 50.0, 50.0);
        let expected = w * (2.0 - ramp - 0.05);
        assert!(
            (p[2] - expected).abs() < 1e-9,
            "θ = {} expected {expected}",
            p[2]
        );
        assert!(p[0].abs() < 1e-12 && p[1].abs() < 1e-12);
        // Keep turning past π: θ stays wrapped.
        drive(&mut sim, cmd, 2.0);
        let p = sim.true_pose();
        assert!((p[2] - wrap_angle(expected + 2.0 * w)).abs() < 1e-9 && p[2] < 0.0);
    }

    #[test]
    fn translating_while_rotating_follows_the_arc() {
        // No lag, no ramp limit: the twist (0.4 m/s, 0, 1 rad/s) holds from t = 0, so the robot
        // runs on a circle of radius 0.4 m; the velocity observation stays in the robot frame.
        let cfg = RobotinoSimConfig {
            accel_limit_rpm_per_s: f64::INFINITY,
            motor_time_constant_s: 0.0,
            ..quiet()
        };
        let mut sim = RobotinoSim::new(cfg.clone(), 0).unwrap();
        let cmd = sim.kinematics().wheel_speeds_from_body(0.4, 0.0, 1.0);
        assert!(
            cmd.iter().all(|m| m.abs() < 3000.0),
            "inside the motor limit: {cmd:?}"
        );
        drive(&mut sim, cmd, 1.5);
        let p = sim.true_pose();
        assert!((p[0] - 0.4 * 1.5f64.sin()).abs() < 1e-12, "pose = {p:?}");
        assert!(
            (p[1] - 0.4 * (1.0 - 1.5f64.cos())).abs() < 1e-12,
            "pose = {p:?}"
        );
        assert!((p[2] - 1.5).abs() < 1e-12);
        let mut obs = [0.0; 6];
        sim.observe(&mut obs).unwrap();
        assert!(
            (obs[3] - 0.4).abs() < 1e-12 && obs[4].abs() < 1e-12 && (obs[5] - 1.0).abs() < 1e-12
        );
        // After turning 90°, pure body-forward motion moves along world +y.
        let mut sim = RobotinoSim::new(cfg, 0).unwrap();
        let turn = sim.kinematics().wheel_speeds_from_body(0.0, 0.0, PI / 2.0);
        drive(&mut sim, turn, 1.0);
        let fwd = sim.kinematics().wheel_speeds_from_body(0.4, 0.0, 0.0);
        drive(&mut sim, fwd, 1.0);
        let p = sim.true_pose();
        assert!(
            p[0].abs() < 1e-12 && (p[1] - 0.4).abs() < 1e-12 && (p[2] - PI / 2.0).abs() < 1e-12
        );
        sim.observe(&mut obs).unwrap();
        assert!((obs[3] - 0.4).abs() < 1e-12 && obs[4].abs() < 1e-12);
    }

    #[test]
    fn acceleration_limit_is_respected() {
        // Without lag the motor speed is the set point: exactly 240 rpm per 50 Hz tick.
        let cfg = RobotinoSimConfig {
            motor_time_constant_s: 0.0,
            ..quiet()
        };
        let mut sim = RobotinoSim::new(cfg, 0).unwrap();
        let limit = 12_000.0 * 0.02;
        sim.apply(&[3000.0, -3000.0, 1000.0]).unwrap();
        let mut prev = sim.wheel_speeds();
        let mut max_change: f64 = 0.0;
        for t in 0..60 {
            if t == 20 {
                sim.apply(&[-3000.0, 3000.0, 0.0]).unwrap(); // full reversal
            }
            sim.tick().unwrap();
            let w = sim.wheel_speeds();
            for i in 0..3 {
                max_change = max_change.max((w[i] - prev[i]).abs());
                assert!((w[i] - prev[i]).abs() <= limit + 1e-9, "tick {t} wheel {i}");
            }
            prev = w;
        }
        assert!(
            (max_change - limit).abs() < 1e-9,
            "the limit must bind: {max_change}"
        );
        assert_eq!(sim.wheel_speeds(), [-3000.0, 3000.0, 0.0]);
        // At a 1 kHz control rate with the default lag, the motor speed between two 50 Hz
        // set-point steps can briefly move faster than the limit (the lag catches up with a
        // 240 rpm step), but over any window of one controller period (20 ticks) it changes by
        // at most limit / controller_hz, and on a long ramp by about that much.
        let cfg = RobotinoSimConfig {
            control_hz: 1000.0,
            ..quiet()
        };
        let mut sim = RobotinoSim::new(cfg, 0).unwrap();
        sim.apply(&[3000.0, -3000.0, 0.0]).unwrap();
        let mut history = vec![sim.wheel_speeds()];
        for _ in 0..1000 {
            sim.tick().unwrap();
            history.push(sim.wheel_speeds());
        }
        let mut max_window: f64 = 0.0;
        for (later, earlier) in history[20..].iter().zip(&history) {
            for (a, b) in later.iter().zip(earlier) {
                max_window = max_window.max((a - b).abs());
            }
        }
        assert!(
            max_window <= limit + 1e-9,
            "max change per 20 ms {max_window}"
        );
        assert!(
            max_window > 0.95 * limit,
            "the limit must bind: {max_window}"
        );
        assert!((history[1000][0] - 3000.0).abs() < 1e-2);
    }

    #[test]
    fn sideways_ramp_turns_unless_it_keeps_direction() {
        // Left at 0.25 m/s for 2 s, then stop: wheels [636.6, −1273.2, 636.6] rpm.
        let run = |keep| {
            let cfg = RobotinoSimConfig {
                ramp_keeps_direction: keep,
                ..quiet()
            };
            let mut sim = RobotinoSim::new(cfg, 0).unwrap();
            let cmd = sim.kinematics().wheel_speeds_from_body(0.0, 0.25, 0.0);
            let limit = 12_000.0 / 50.0;
            let mut prev = sim.set_points();
            let mut max_turn: f64 = 0.0;
            sim.apply(&cmd).unwrap();
            for t in 0..150 {
                if t == 100 {
                    sim.apply(&[0.0; 3]).unwrap();
                }
                sim.tick().unwrap();
                let sp = sim.set_points();
                for i in 0..3 {
                    assert!((sp[i] - prev[i]).abs() <= limit + 1e-9);
                }
                prev = sp;
                max_turn = max_turn.max(sim.true_pose()[2].abs());
            }
            (sim.true_pose(), max_turn)
        };
        let (kept, max_turn) = run(true);
        assert!(
            kept[0].abs() < 1e-12 && max_turn < 1e-12,
            "{kept:?} {max_turn}"
        );
        assert!(kept[1] > 0.45);
        // Per-wheel ramps: wheels 0 and 2 (636.6 rpm) arrive before wheel 1 (1273.2 rpm), so the
        // wheel-speed sum, and with it ω, is positive while speeding up (2·min(240k, 636.6) −
        // min(240k, 1273.2) over periods k = 1…6: 240, 480, 553.2, 313.2, 73.2 rpm, i.e.
        // 1659.6 rpm·0.02 s / (3 k rb) = 0.0124 rad) and negative by as much while stopping: the
        // robot ends with θ = 0 but drove the 0.5 m with a yaw of ~0.012 rad, which shifts it
        // ~6 mm sideways (−x).
        let k = RobotinoSimConfig::default().geometry.rpm_per_mps();
        let (per_wheel, max_turn) = run(false);
        let expected_turn = 1659.6 * 0.02 / (3.0 * k * 0.175);
        assert!(
            (max_turn - expected_turn).abs() < 1e-4,
            "max θ {max_turn} expected {expected_turn}"
        );
        assert!(
            per_wheel[2].abs() < 1e-9,
            "θ returns to 0: {}",
            per_wheel[2]
        );
        assert!(
            per_wheel[0] < -0.004 && per_wheel[0] > -0.008,
            "{per_wheel:?}"
        );
    }

    #[test]
    fn body_ramp_limits_body_acceleration() {
        let cfg = RobotinoSimConfig {
            body_ramp: Some(BodyRampConfig::default()),
            ..quiet()
        };
        let mut sim = RobotinoSim::new(cfg, 0).unwrap();
        // Forward at 0.3 m/s: vx ramps by 0.2 m/s² · 0.02 s = 0.004 m/s a period, 75 periods,
        // so the wheel ramp (240 rpm a period) never binds.
        let v = 0.3;
        let cmd = sim.kinematics().wheel_speeds_from_body(v, 0.0, 0.0);
        sim.apply(&cmd).unwrap();
        let mut obs = [0.0; 6];
        let mut prev_vx = 0.0;
        for t in 0..150 {
            sim.tick().unwrap();
            sim.observe(&mut obs).unwrap();
            assert!(obs[3] - prev_vx <= 0.004 + 1e-12, "tick {t}");
            assert!(obs[4].abs() < 1e-12 && obs[5].abs() < 1e-12);
            prev_vx = obs[3];
        }
        assert!((obs[3] - v).abs() < 1e-6);
        let x_stop = sim.true_pose()[0];
        sim.apply(&[0.0; 3]).unwrap();
        for _ in 0..150 {
            sim.tick().unwrap();
        }
        // Set point v − 0.004k over periods k = 1…75, plus the lag's τ·v:
        // 0.02 · (75 · 0.3 − 0.004 · 2850) + 0.05 · 0.3 = 0.222 + 0.015 = 0.237 m.
        let braking = sim.true_pose()[0] - x_stop;
        assert!((braking - 0.237).abs() < 1e-6, "braking {braking}");
        // Diagonal commands ramp each axis separately, like the Robotino daemon.
        let mut sim = RobotinoSim::new(cfg_body_ramp(), 0).unwrap();
        let cmd = sim.kinematics().wheel_speeds_from_body(0.1, 0.3, 0.0);
        sim.apply(&cmd).unwrap();
        for _ in 0..50 {
            sim.tick().unwrap();
        }
        sim.observe(&mut obs).unwrap();
        assert!(
            (obs[3] - 0.1).abs() < 1e-3 && (obs[4] - 0.2).abs() < 0.01,
            "{obs:?}"
        );
        // Config: a `[body_ramp]` table enables it with defaults for missing fields.
        let c: RobotinoSimConfig =
            toml::from_str("[body_ramp]\nlinear_accel_mps2 = 0.5\n").unwrap();
        let b = c.body_ramp.unwrap();
        assert_eq!(b.linear_accel_mps2, 0.5);
        assert_eq!(b.angular_accel_radps2, std::f64::consts::FRAC_PI_2);
        let bad = RobotinoSimConfig {
            body_ramp: Some(BodyRampConfig {
                linear_accel_mps2: 0.0,
                ..Default::default()
            }),
            ..Default::default()
        };
        assert!(RobotinoSim::new(bad, 0).is_err());
    }

    fn cfg_body_ramp() -> RobotinoSimConfig {
        RobotinoSimConfig {
            body_ramp: Some(BodyRampConfig::default()),
            ..quiet()
        }
    }

    #[test]
    fn observation_noise_matches_config() {
        let cfg = RobotinoSimConfig {
            wheel_speed_noise_rel: 0.0,
            odometry_xy_noise_m: 0.001,
            odometry_theta_noise_rad: 0.002,
            ..Default::default()
        };
        let mut sim = RobotinoSim::new(cfg, 42).unwrap();
        let n = 20_000;
        let mut sum = [0.0; 3];
        let mut sq = [0.0; 3];
        let mut obs = [0.0; 6];
        for _ in 0..n {
            sim.observe(&mut obs).unwrap();
            for i in 0..3 {
                sum[i] += obs[i];
                sq[i] += obs[i] * obs[i];
            }
            assert_eq!(&obs[3..], &[0.0; 3]);
        }
        assert_eq!(sim.true_pose(), [0.0; 3]);
        let nf = n as f64;
        for (i, sigma) in [0.001, 0.001, 0.002].into_iter().enumerate() {
            let mean = sum[i] / nf;
            let std = (sq[i] / nf - mean * mean).sqrt();
            assert!(mean.abs() < 4.0 * sigma / nf.sqrt(), "dim {i}: mean {mean}");
            assert!(
                (std / sigma - 1.0).abs() < 4.0 / (2.0 * nf).sqrt(),
                "dim {i}: std {std}"
            );
        }
    }

    #[test]
    fn wheel_slip_spread_matches_config_and_is_seeded() {
        // Forward error from slip: per controller period the floor sees (1 + (ε0 + ε2)/2) times
        // the clean displacement d_k, so std(x) = σ/√2 · sqrt(Σ d_k²).
        let v = 0.5;
        let mut clean = RobotinoSim::new(quiet(), 0).unwrap();
        let cmd = clean.kinematics().wheel_speeds_from_body(v, 0.0, 0.0);
        clean.apply(&cmd).unwrap();
        let mut sum_d2 = 0.0;
        for _ in 0..100 {
            let x0 = clean.true_pose()[0];
            clean.tick().unwrap();
            sum_d2 += (clean.true_pose()[0] - x0).powi(2);
        }
        let x_clean = clean.true_pose()[0];
        let sigma = 0.01;
        let predicted = sigma / 2f64.sqrt() * sum_d2.sqrt();
        let cfg = RobotinoSimConfig {
            wheel_speed_noise_rel: sigma,
            ..quiet()
        };
        let runs = 400;
        let mut xs = Vec::with_capacity(runs);
        for seed in 0..runs as u64 {
            let mut sim = RobotinoSim::new(cfg.clone(), seed).unwrap();
            drive(&mut sim, cmd, 2.0);
            xs.push(sim.true_pose()[0]);
            // The encoders do not see slip.
            let mut obs = [0.0; 6];
            sim.observe(&mut obs).unwrap();
            assert!((obs[3] - v).abs() < 1e-9);
        }
        let mean = xs.iter().sum::<f64>() / runs as f64;
        let std = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (runs - 1) as f64).sqrt();
        assert!((mean - x_clean).abs() < 4.0 * predicted / (runs as f64).sqrt());
        assert!(
            (std / predicted - 1.0).abs() < 0.2,
            "std {std} predicted {predicted}"
        );
        // Same seed, same trajectory; different seed, different one.
        let run = |seed| {
            let mut sim = RobotinoSim::new(RobotinoSimConfig::default(), seed).unwrap();
            drive(&mut sim, cmd, 1.0);
            let mut obs = [0.0; 6];
            sim.observe(&mut obs).unwrap();
            (sim.true_pose(), obs)
        };
        assert_eq!(run(7), run(7));
        assert_ne!(run(7).0, run(8).0);
        let mut sim = RobotinoSim::new(RobotinoSimConfig::default(), 7).unwrap();
        drive(&mut sim, [500.0; 3], 0.5);
        sim.reset().unwrap();
        sim.reseed(7);
        drive(&mut sim, cmd, 1.0);
        let mut obs = [0.0; 6];
        sim.observe(&mut obs).unwrap();
        assert_eq!(
            (sim.true_pose(), obs),
            run(7),
            "reset + reseed restores the episode"
        );
    }

    #[test]
    fn reset_returns_to_rest_at_origin() {
        let mut sim = RobotinoSim::new(RobotinoSimConfig::default(), 3).unwrap();
        drive(&mut sim, [1000.0, -2000.0, 500.0], 1.0);
        assert!(sim.true_pose()[0].abs() > 0.01);
        sim.reset().unwrap();
        assert_eq!(sim.true_pose(), [0.0; 3]);
        assert_eq!(sim.wheel_speeds(), [0.0; 3]);
        assert_eq!(sim.set_points(), [0.0; 3]);
        assert_eq!(sim.command(), [0.0; 3]);
        assert_eq!(sim.elapsed_seconds(), 0.0);
        sim.tick().unwrap();
        assert_eq!(
            sim.true_pose(),
            [0.0; 3],
            "no motion after reset without a command"
        );
    }

    #[test]
    fn braking_from_full_speed_adds_distance() {
        let mut sim = RobotinoSim::new(quiet(), 0).unwrap();
        let full = [-3000.0, 0.0, 3000.0]; // full forward speed
        let (v, _, _) = sim.kinematics().body_from_wheel_speeds(full);
        assert!((v - 0.680).abs() < 1e-3, "full forward speed {v}");
        drive(&mut sim, full, 2.0);
        let x_stop = sim.true_pose()[0];
        drive(&mut sim, [0.0; 3], 1.0);
        let braking = sim.true_pose()[0] - x_stop;
        // Ramp 3000 → 0 by 240 rpm a period: Σ_{k=1..12} 0.02·(1 − k·0.08) = 0.1152 s of full
        // speed, plus the lag's τ = 0.05 s: 0.680 · 0.1652 = 0.1124 m.
        assert!((ramp_deficit(3000.0, 240.0, 50.0) - 0.1152).abs() < 1e-12);
        let expected = v * (ramp_deficit(3000.0, 240.0, 50.0) + 0.05);
        eprintln!("braking distance from full speed ({v:.3} m/s) with defaults: {braking:.4} m");
        assert!(braking > 0.0);
        assert!(
            (braking - expected).abs() < 1e-6,
            "braking {braking} expected {expected}"
        );
        assert!(sim.wheel_speeds().iter().all(|w| w.abs() < 1e-2));
    }
}
