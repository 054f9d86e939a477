//! One validation pass over a whole run config, run by `pvi run` before any child starts and
//! by every stack binary (and `pvi learn`, `pvi experiment`) at start.
//!
//! It runs the checks each section has ([`RunConfig`]'s `Validate`: task, episodes, the
//! simulator, the learner), then the `[stack]` table, then every number those leave out, then
//! the checks across sections (the plant backend against the task, the two motor limits, the
//! learner's size limit). Every number is range-checked: finite, positive where it must be,
//! and bounded where memory or time grows with it. An error names the file and line or the
//! override, the dotted key and the range (see [`crate::config`]).

use crate::config::{check_range, ensure, ConfigError, Validate, ValidationError};
use crate::learn::control_rate::{
    apply_control_rate, control_rate, with_control_rate_aliases, CONTROL_RATE_KEY,
};
use crate::learn::run::PlantBackend;
use crate::learn::{foreign_key, RunConfig, TaskKind};
use crate::policy::SearchConfig;
use std::ops::Bound::{Excluded, Included};
use std::path::Path;

/// Most transitions a learner's data set may hold (`episodes.count` × `task.decisions`), and
/// the default limit of `pvi fit`. The dynamics fit keeps the pairwise squared differences of
/// every GP input column and several n × n matrices per state dimension, so its memory grows
/// as n² (the differences alone: 9 inputs × 4000² × 8 B ≈ 1.2 GB for the robot) and its time
/// as n³ (a 500-point fit takes ≈ 24 s); past this limit a run is refused at start rather than
/// aborted for lack of memory later (a 34,752-row fit asked for 43 GB at once).
pub const MAX_LEARNER_TRANSITIONS: usize = 4000;

/// Loads the run config at `path` with `overrides` and checks the whole of it (see the module
/// documentation); the task's absent keys are set to their defaults, so the config a run
/// records is the one it used.
pub fn load_run_config(path: &Path, overrides: &[String]) -> Result<RunConfig, ConfigError> {
    let overrides = with_control_rate_aliases(overrides);
    let mut config: RunConfig =
        crate::config::load_prepared(path, &overrides, resolve_gymnasium, check_run_config)?;
    config.task = config.task.with_defaults();
    // Checked by check_run_config: one rate.
    let hz = control_rate(&config).map_err(|e| ConfigError::Invalid {
        file: path.display().to_string(),
        line: None,
        origin: None,
        key: e.key,
        reason: e.reason,
    })?;
    apply_control_rate(&mut config, hz);
    Ok(config)
}

/// With `plant.backend = "gymnasium"`: checks `[plant.gymnasium]`, asks the bridge for the
/// environment's spaces (unless the config records them, as a run's `run.json` does) and fills
/// in the task keys they give. Any other backend is left as it is.
pub fn resolve_gymnasium(c: &mut RunConfig) -> Result<(), ValidationError> {
    if c.plant.backend != PlantBackend::Gymnasium {
        return Ok(());
    }
    check_gymnasium_numbers(&c.plant.gymnasium)?;
    check_gymnasium_names(&c.plant.gymnasium)?;
    if c.plant.gymnasium.spaces.is_none() {
        let spaces = crate::plant::gymnasium::describe(&c.plant.gymnasium)
            .map_err(|e| ValidationError::new("plant.gymnasium.env", e.message))?;
        c.plant.gymnasium.spaces = Some(spaces);
    }
    if let Some(spaces) = &c.plant.gymnasium.spaces {
        c.task
            .resolve_gymnasium(&spaces.observation)
            .map_err(|e| e.within("task"))?;
    }
    Ok(())
}

/// The `[plant.gymnasium]` names the bridge is started with: an environment and an
/// interpreter (its numbers are [`check_gymnasium_numbers`]').
fn check_gymnasium_names(
    g: &crate::plant::gymnasium::GymnasiumConfig,
) -> Result<(), ValidationError> {
    ensure(!g.env.trim().is_empty(), "plant.gymnasium.env", || {
        "is required with plant.backend = \"gymnasium\": a registered id (\"Pendulum-v1\") or \"module:Id\"".into()
    })?;
    ensure(
        !g.python.trim().is_empty(),
        "plant.gymnasium.python",
        || "must name a Python interpreter, got an empty string".into(),
    )
}

/// The numbers of `[plant.gymnasium]`, checked whatever the backend (as the other tables are).
fn check_gymnasium_numbers(
    g: &crate::plant::gymnasium::GymnasiumConfig,
) -> Result<(), ValidationError> {
    let seconds = (Excluded(0.0), Included(3600.0));
    check_range("plant.gymnasium.step_timeout_s", g.step_timeout_s, seconds)?;
    check_range(
        "plant.gymnasium.start_timeout_s",
        g.start_timeout_s,
        seconds,
    )?;
    if let Some(state) = &g.initial_state {
        for (i, v) in state.iter().enumerate() {
            check_range(
                &format!("plant.gymnasium.initial_state[{i}]"),
                *v,
                -1e9..=1e9,
            )?;
        }
    }
    Ok(())
}

/// The environment's spaces against what the task needs of them: the mountain car's two
/// entries and one force, and for either task an action and a learning state within the
/// stack's message capacities.
fn check_gymnasium_spaces(c: &RunConfig) -> Result<(), ValidationError> {
    use crate::ipc::messages::{MAX_ACTION_DIM, MAX_STATE_DIM};
    let Some(spaces) = &c.plant.gymnasium.spaces else {
        return Err(ValidationError::new(
            "plant.gymnasium.spaces",
            "is not resolved: load the config with load_run_config, which asks the bridge",
        ));
    };
    let env = &c.plant.gymnasium.env;
    let (obs, act) = (&spaces.observation, &spaces.action);
    let (lo, hi) = act.finite_bounds().map_err(|i| {
        ValidationError::new(
            "plant.gymnasium.env",
            format!(
                "\"{env}\" has an unbounded action space (entry {i}): PVI searches a bounded Box"
            ),
        )
    })?;
    ensure(act.dim <= MAX_ACTION_DIM, "plant.gymnasium.env", || {
        format!(
            "\"{env}\" has {} action entries: the stack carries at most {MAX_ACTION_DIM}",
            act.dim
        )
    })?;
    if c.task.kind == TaskKind::MountainCar {
        ensure(
            obs.dim == 2 && act.dim == 1 && lo == [-1.0] && hi == [1.0],
            "plant.gymnasium.env",
            || {
                format!(
                    "\"{env}\" does not look like MountainCarContinuous (task.kind = \"mountain-car\" expects \
                     an observation (x, v) and one force in [-1, 1]), got {} observation entries and \
                     actions in {lo:?}..{hi:?}",
                    obs.dim
                )
            },
        )?;
    }
    let state = c.task().state_dim();
    ensure(state <= MAX_STATE_DIM, "task.state_dims", || {
        format!(
            "has {state} entries: the stack carries a learning state of at most {MAX_STATE_DIM}"
        )
    })
}

/// A `[plant]` table of another task's plant, set away from its defaults, is an error naming
/// it: it would be ignored. (Both robot tables are the robot's whatever the backend, so a
/// config swaps `plant.backend` without removing one.)
fn check_plant_tables_fit_the_task(c: &RunConfig) -> Result<(), ValidationError> {
    use TaskKind::{MountainCar, Robotino};
    let p = &c.plant;
    let tables = [
        ("plant.robotino", Robotino, p.robotino != Default::default()),
        (
            "plant.robotino_rest",
            Robotino,
            p.robotino_rest != Default::default(),
        ),
        (
            "plant.mountain_car",
            MountainCar,
            p.mountain_car != Default::default(),
        ),
    ];
    match foreign_key(c.task.kind, &tables) {
        Some((table, owner)) => Err(ValidationError::new(
            table,
            format!(
                "applies only to task.kind = \"{}\", and this task is \"{}\" (remove the table)",
                owner.name(),
                c.task.kind.name()
            ),
        )),
        None => Ok(()),
    }
}

/// A check of a section that reports `"<field> <what is wrong>"` as one string, as the plant
/// configs do, turned into an error on the key `<section>.<field>`.
fn field_error(section: &str, message: String) -> ValidationError {
    let (field, reason) = message.split_once(' ').unwrap_or((&message, ""));
    if !field.is_empty()
        && field
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '.')
    {
        ValidationError::new(format!("{section}.{field}"), reason.to_string())
    } else {
        ValidationError::new(section, message)
    }
}

/// The action-search settings under `key`.
fn check_search(key: &str, s: &SearchConfig) -> Result<(), ValidationError> {
    let k = |field: &str| format!("{key}.{field}");
    check_range(&k("max_iterations"), s.max_iterations, 1..=100_000)?;
    check_range(&k("gradient_tolerance"), s.gradient_tolerance, 0.0..=1e3)?;
    check_range(&k("halton_starts"), s.halton_starts, 0..=10_000)?;
    check_range(&k("refine_best"), s.refine_best, 0..=10_000)?;
    check_range(&k("gain_tolerance"), s.gain_tolerance, 0.0..=1.0)?;
    check_range(
        &k("initial_step"),
        s.initial_step,
        (Excluded(0.0), Included(2.0)),
    )
}

/// Indices into the learning state: each below `state_dim`, no two equal.
fn check_indices(key: &str, indices: &[usize], state_dim: usize) -> Result<(), ValidationError> {
    for (i, &ix) in indices.iter().enumerate() {
        check_range(&format!("{key}[{i}]"), ix, 0..state_dim)?;
        ensure(!indices[..i].contains(&ix), key, || {
            format!("lists entry {ix} twice: {indices:?}")
        })?;
    }
    Ok(())
}

/// Upper bounds of a drive geometry under `key` (the lower ones are its own check's).
fn check_geometry(
    key: &str,
    g: &crate::plant::robotino::OmniDriveGeometry,
) -> Result<(), ValidationError> {
    for (i, a) in g.wheel_angles_rad.iter().enumerate() {
        check_range(&format!("{key}.wheel_angles_rad[{i}]"), *a, -7.0..=7.0)?;
    }
    check_range(&format!("{key}.rb"), g.rb, (Excluded(0.0), Included(10.0)))?;
    check_range(&format!("{key}.rw"), g.rw, (Excluded(0.0), Included(10.0)))?;
    check_range(
        &format!("{key}.gear"),
        g.gear,
        (Excluded(0.0), Included(1e4)),
    )
}

/// The simulator's numbers, bounded above as well (its own check wants them positive only).
fn check_robotino_sim(
    r: &crate::plant::robotino::RobotinoSimConfig,
) -> Result<(), ValidationError> {
    let k = |field: &str| format!("plant.robotino.{field}");
    check_geometry("plant.robotino.geometry", &r.geometry)?;
    let positive = (Excluded(0.0), Included(1e4));
    check_range(&k("control_hz"), r.control_hz, positive)?;
    check_range(&k("controller_hz"), r.controller_hz, positive)?;
    check_range(
        &k("motor_limit_rpm"),
        r.motor_limit_rpm,
        (Excluded(0.0), Included(1e5)),
    )?;
    // inf disables the limit (documented), so it is bounded below only.
    check_range(
        &k("accel_limit_rpm_per_s"),
        r.accel_limit_rpm_per_s,
        (Excluded(0.0), Included(f64::INFINITY)),
    )?;
    if let Some(b) = &r.body_ramp {
        let any = (Excluded(0.0), Included(f64::INFINITY));
        check_range(&k("body_ramp.linear_accel_mps2"), b.linear_accel_mps2, any)?;
        check_range(
            &k("body_ramp.angular_accel_radps2"),
            b.angular_accel_radps2,
            any,
        )?;
    }
    check_range(
        &k("motor_time_constant_s"),
        r.motor_time_constant_s,
        0.0..=10.0,
    )?;
    check_range(
        &k("wheel_speed_noise_rel"),
        r.wheel_speed_noise_rel,
        0.0..=1.0,
    )?;
    check_range(&k("odometry_xy_noise_m"), r.odometry_xy_noise_m, 0.0..=1.0)?;
    check_range(
        &k("odometry_theta_noise_rad"),
        r.odometry_theta_noise_rad,
        0.0..=std::f64::consts::PI,
    )?;
    check_range(&k("substep_s"), r.substep_s, (Excluded(0.0), Included(1.0)))
}

/// The whole check of a run config.
pub fn check_run_config(c: &RunConfig) -> Result<(), ValidationError> {
    // First the bounds the sections' own checks lack, so that a huge value is reported as
    // itself, not by what it breaks (a 1e300 m wheel base gives a singular wheel matrix).
    check_robotino_sim(&c.plant.robotino)?;
    check_geometry(
        "plant.robotino_rest.geometry",
        &c.plant.robotino_rest.geometry,
    )?;
    c.validate().map_err(|e| {
        if e.key == "plant.robotino" {
            field_error("plant.robotino", e.reason)
        } else {
            e
        }
    })?;
    c.stack.validate().map_err(|e| e.within("stack"))?;

    // [task]: the counts, bounded (memory and time grow with them).
    check_range("task.decisions", c.task.decisions, 1..=100_000)?;
    check_range("task.decision_every", c.task.decision_every, 1..=100_000)?;

    // [plant]: every backend's table, used or not.
    check_gymnasium_numbers(&c.plant.gymnasium)?;
    if let Some(x) = c.plant.mountain_car.start_position {
        check_range(
            "plant.mountain_car.start_position",
            x,
            crate::plant::mountain_car::MIN_POSITION..=crate::plant::mountain_car::MAX_POSITION,
        )?;
    }
    let rest = &c.plant.robotino_rest;
    let k = |field: &str| format!("plant.robotino_rest.{field}");
    check_range(
        &k("motor_limit_rpm"),
        rest.motor_limit_rpm,
        (Excluded(0.0), Included(1e5)),
    )?;
    check_range(
        &k("rest_speed_mps"),
        rest.rest_speed_mps,
        (Excluded(0.0), Included(10.0)),
    )?;
    check_range(
        &k("rest_omega_radps"),
        rest.rest_omega_radps,
        (Excluded(0.0), Included(100.0)),
    )?;
    check_range(
        &k("reconnect_timeout_s"),
        rest.reconnect_timeout_s,
        (
            Excluded(0.0),
            Included(crate::plant::robotino::rest::MAX_RECONNECT_TIMEOUT_S),
        ),
    )?;
    // The integer keys (request timeout, retry budget below the robot's 200 ms watchdog,
    // keep-alive, polls, rest detection) are bounded by the bridge's own check.
    rest.validate()
        .map_err(|m| field_error("plant.robotino_rest", m))?;
    // One control rate (each older key is range-checked above), within what the plant that
    // runs at it can do; the key itself first, so that a NaN is named as such rather than as a
    // disagreement with an older key.
    let rate_range = (
        Excluded(0.0),
        Included(match (c.task.kind, c.plant.backend) {
            (TaskKind::MountainCar | TaskKind::Gymnasium, _) => 1e5,
            (TaskKind::Robotino, PlantBackend::Gymnasium) => 1e5,
            (TaskKind::Robotino, PlantBackend::Sim) => 1e4,
            (TaskKind::Robotino, PlantBackend::RobotinoRest) => 1e3,
        }),
    );
    if let Some(hz) = c.plant.control_hz {
        check_range(CONTROL_RATE_KEY, hz, rate_range)?;
    }
    check_range(CONTROL_RATE_KEY, control_rate(c)?, rate_range)?;

    // [learner]: the numbers its own check leaves out.
    let l = &c.learner;
    let task = c.task();
    check_range("learner.dynamics.restarts", l.dynamics.restarts, 0..=64)?;
    check_range(
        "learner.dynamics.max_iterations",
        l.dynamics.max_iterations,
        1..=100_000,
    )?;
    check_range("learner.dynamics.ridge", l.dynamics.ridge, 0.0..=1e6)?;
    check_range(
        "learner.dynamics.bounds.noise_floor",
        l.dynamics.bounds.noise_floor,
        (Excluded(0.0), Included(1.0)),
    )?;
    for (key, r) in [
        ("lengthscale", l.dynamics.bounds.lengthscale),
        ("signal_std", l.dynamics.bounds.signal_std),
        ("noise_std", l.dynamics.bounds.noise_std),
    ] {
        for (i, v) in r.iter().enumerate() {
            check_range(
                &format!("learner.dynamics.bounds.{key}[{i}]"),
                *v,
                1e-12..=1e12,
            )?;
        }
    }
    if let Some(inputs) = &l.dynamics.state_inputs {
        check_indices("learner.dynamics.state_inputs", inputs, task.state_dim())?;
    }
    if let Some(pose) = &l.dynamics.planar_pose {
        check_indices("learner.dynamics.planar_pose", pose, task.state_dim())?;
    }
    check_range(
        "learner.support.spread_candidates",
        l.support.spread_candidates,
        0..=1_000_000,
    )?;
    check_range(
        "learner.support.max_points",
        l.support.max_points,
        1..=5_000,
    )?;
    check_range("learner.vi.max_sweeps", l.vi.max_sweeps, 1..=100_000)?;
    check_range(
        "learner.vi.reward_max",
        l.vi.reward_max,
        (Excluded(0.0), Included(1e9)),
    )?;
    check_search("learner.vi.search", &l.vi.search)?;

    // [policy]
    check_search("policy.search", &c.policy.search)?;
    if let Some(budget) = c.policy.budget_us {
        check_range(
            "policy.budget_us",
            budget,
            (Excluded(0.0), Included(crate::controller::MAX_BUDGET_US)),
        )?;
    }
    if let Some(lead) = c.policy.warm_up_us {
        check_range(
            "policy.warm_up_us",
            lead,
            (Excluded(0.0), Included(crate::controller::MAX_WARM_UP_US)),
        )?;
    }
    check_range(
        "policy.lookahead.radius",
        c.policy.lookahead.radius,
        (
            Excluded(0.0),
            Included(crate::controller::MAX_LOOKAHEAD_RADIUS),
        ),
    )?;

    // Across sections.
    check_plant_tables_fit_the_task(c)?;
    if c.plant.backend != PlantBackend::Gymnasium
        && c.plant.gymnasium != crate::plant::gymnasium::GymnasiumConfig::default()
    {
        return Err(ValidationError::new(
            "plant.gymnasium",
            "applies only to plant.backend = \"gymnasium\" (remove the table, or set the backend)",
        ));
    }
    match (c.task.kind, c.plant.backend) {
        (TaskKind::Robotino, PlantBackend::Gymnasium) => {
            return Err(ValidationError::new(
                "plant.backend",
                "is \"gymnasium\", which drives task.kind = \"gymnasium\" or \"mountain-car\" (this task is \"robotino\")",
            ))
        }
        (TaskKind::Gymnasium, PlantBackend::Sim | PlantBackend::RobotinoRest) => {
            return Err(ValidationError::new(
                "plant.backend",
                "must be \"gymnasium\" for task.kind = \"gymnasium\" (the environment is the plant)",
            ))
        }
        (_, PlantBackend::Gymnasium) => {
            // Its numbers are checked with the other plant tables above.
            check_gymnasium_names(&c.plant.gymnasium)?;
            check_gymnasium_spaces(c)?;
        }
        (TaskKind::MountainCar, PlantBackend::RobotinoRest) => {
            return Err(ValidationError::new(
                "plant.backend",
                "is \"robotino-rest\", which drives only the robotino task (task.kind = \"mountain-car\")",
            ))
        }
        (TaskKind::Robotino, PlantBackend::RobotinoRest) => {
            let box_limit = c.plant.robotino.motor_limit_rpm;
            ensure(
                rest.motor_limit_rpm == box_limit,
                "plant.robotino_rest.motor_limit_rpm",
                || {
                    format!(
                        "must equal plant.robotino.motor_limit_rpm = {box_limit} (the task's action box), got {}",
                        rest.motor_limit_rpm
                    )
                },
            )?;
        }
        _ => {}
    }
    let transitions = c.episodes.count.saturating_mul(c.task.decisions);
    ensure(
        transitions <= MAX_LEARNER_TRANSITIONS,
        "episodes.count",
        || {
            format!(
                "× task.decisions = {} × {} = {transitions} transitions: more than the learner's limit of {MAX_LEARNER_TRANSITIONS} (the dynamics fit's memory grows as the square of the transitions)",
                c.episodes.count, c.task.decisions
            )
        },
    )
}
