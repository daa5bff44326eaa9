//! The simulator against independent truths: Newton's laws for the whole body, exact
//! state access and bit-for-bit replay from snapshots.

use std::sync::Arc;

use gps_biped::biped::{self, ACTION_DIM, Link, NQ, NUM_LINKS, STATE_DIM, Skeleton, State};
use gps_biped::simulator::{SimConfig, Simulator};
use gps_biped::task;
use gps_biped::terrain::{Terrain, TerrainSpec};

fn terrain() -> Arc<Terrain> {
    Arc::new(Terrain::generate("physics", 42, TerrainSpec::default()))
}

/// Internal torques that keep the joints moving without hitting their limits.
fn wiggle(step: usize) -> [f64; ACTION_DIM] {
    let t = step as f64 * 0.01;
    std::array::from_fn(|i| 30.0 * (3.0 * t + i as f64).sin())
}

/// A mid-air pose with every joint bent and moving.
fn airborne_state() -> State {
    let mut s = [0.0; STATE_DIM];
    let q = [0.3, 3.0, 0.1, 0.4, -0.6, 0.2, -0.3, -0.3, -0.1];
    let v = [0.5, 1.0, 0.3, -0.5, 0.8, 0.2, 0.4, -0.7, 0.3];
    s[..NQ].copy_from_slice(&q);
    s[NQ..].copy_from_slice(&v);
    s
}

/// Whole-body centre of mass, its velocity, and the angular momentum about the world
/// origin, from the state through the biped's own kinematics (not rapier's).
fn momentum(s: &State) -> ([f64; 2], [f64; 2], f64) {
    let q = &s[..NQ];
    let qd = &s[NQ..];
    let eps = 1e-6;
    let shifted =
        |sign: f64| -> Vec<f64> { q.iter().zip(qd).map(|(a, b)| a + sign * eps * b).collect() };
    let (plus, minus) = (
        biped::link_poses(&shifted(1.0)),
        biped::link_poses(&shifted(-1.0)),
    );
    let now = biped::link_poses(q);
    let mut p = [0.0; 2];
    let mut l = 0.0;
    for i in 0..NUM_LINKS {
        let spec = Link::ALL[i].spec();
        let c = now[i].apply(spec.com);
        let (cp, cm) = (plus[i].apply(spec.com), minus[i].apply(spec.com));
        let v = [(cp[0] - cm[0]) / (2.0 * eps), (cp[1] - cm[1]) / (2.0 * eps)];
        let w = (plus[i].angle - minus[i].angle) / (2.0 * eps);
        p[0] += spec.mass * v[0];
        p[1] += spec.mass * v[1];
        l += spec.inertia * w + spec.mass * (c[0] * v[1] - c[1] * v[0]);
    }
    let m = biped::total_mass();
    (Skeleton::new(q).com, [p[0] / m, p[1] / m], l)
}

/// Rapier's multibody integrator is first order: at the default step the checks below
/// hold to a fraction of a percent, and ten times finer they hold ten times tighter.
fn steps_and_tolerances() -> [(usize, f64); 2] {
    let default = SimConfig::default().substeps;
    [(default, 0.25), (10 * default, 0.025)]
}

#[test]
fn free_fall_centre_of_mass_accelerates_at_g_despite_joint_torques() {
    for (substeps, tol) in steps_and_tolerances() {
        free_fall(substeps, tol);
    }
}

fn free_fall(substeps: usize, tol: f64) {
    let config = SimConfig {
        ground: false,
        substeps,
        motor_noise: 0.0,
        ..SimConfig::default()
    };
    let mut sim = Simulator::new(terrain(), config, 0).unwrap();
    sim.set_state(&airborne_state());
    let dt = config.control_dt;
    let mut com = vec![momentum(&sim.state()).0];
    for k in 0..60 {
        sim.step(&wiggle(k)).unwrap();
        com.push(momentum(&sim.state()).0);
    }
    for k in 1..com.len() - 1 {
        let ay = (com[k + 1][1] - 2.0 * com[k][1] + com[k - 1][1]) / (dt * dt);
        let ax = (com[k + 1][0] - 2.0 * com[k][0] + com[k - 1][0]) / (dt * dt);
        assert!(
            (ay + 9.81).abs() < tol,
            "{substeps} substeps, step {k}: vertical acceleration {ay}"
        );
        assert!(
            ax.abs() < tol,
            "{substeps} substeps, step {k}: horizontal acceleration {ax}"
        );
    }
}

#[test]
fn without_gravity_or_contact_internal_torques_conserve_momentum() {
    let [(coarse, _), (fine, _)] = steps_and_tolerances();
    let (dv_coarse, dl_coarse) = momentum_drift(coarse);
    let (dv_fine, dl_fine) = momentum_drift(fine);
    eprintln!(
        "drift over 1 s: {coarse} substeps {dv_coarse:.2e} m/s {dl_coarse:.2e}; {fine} substeps {dv_fine:.2e} m/s {dl_fine:.2e}"
    );
    // The COM moves at about 1.1 m/s; its velocity and the angular momentum drift by
    // under 2% at the default step, and shrink with the step as a first-order method's do.
    assert!(dv_coarse < 0.01 && dl_coarse < 0.02);
    assert!(dv_fine < 0.2 * dv_coarse && dl_fine < 0.2 * dl_coarse);
}

/// Largest change of the COM velocity (m/s) and relative change of the angular
/// momentum over 1 s of free flight with internal torques.
fn momentum_drift(substeps: usize) -> (f64, f64) {
    let config = SimConfig {
        ground: false,
        substeps,
        gravity: 0.0,
        motor_noise: 0.0,
        ..SimConfig::default()
    };
    let mut sim = Simulator::new(terrain(), config, 0).unwrap();
    sim.set_state(&airborne_state());
    let (_, v0, l0) = momentum(&sim.state());
    let (mut moved, mut dv, mut dl) = (0.0f64, 0.0f64, 0.0f64);
    for k in 0..100 {
        sim.step(&wiggle(k)).unwrap();
        let s = sim.state();
        let (_, v, l) = momentum(&s);
        moved = moved.max((s[3] - airborne_state()[3]).abs());
        dv = dv.max((v[0] - v0[0]).hypot(v[1] - v0[1]));
        dl = dl.max((l - l0).abs() / l0.abs());
    }
    assert!(
        moved > 0.1,
        "the torques really moved the joints ({moved} rad)"
    );
    (dv, dl)
}

#[test]
fn set_then_get_state_is_exact() {
    let mut sim = Simulator::new(terrain(), SimConfig::default(), 0).unwrap();
    sim.step(&wiggle(0)).unwrap();
    let s = airborne_state();
    sim.set_state(&s);
    assert_eq!(sim.state(), s);
    // Values that do not round-trip through `a + (b - a)` exactly.
    let mut odd = s;
    odd[0] = 0.1 + 0.2;
    odd[3] = 1.0 / 3.0;
    odd[NQ + 4] = std::f64::consts::PI;
    sim.set_state(&odd);
    assert_eq!(sim.state(), odd);
}

#[test]
fn kinematics_agree_with_rapier_link_poses() {
    let mut sim = Simulator::new(terrain(), SimConfig::default(), 0).unwrap();
    sim.set_state(&airborne_state());
    for k in 0..20 {
        sim.step(&wiggle(k)).unwrap();
    }
    let ours = biped::link_poses(&sim.state()[..NQ]);
    for (a, b) in ours.iter().zip(sim.rapier_link_poses()) {
        assert!(
            (a.x - b.x).abs() < 1e-9 && (a.y - b.y).abs() < 1e-9,
            "{a:?} vs {b:?}"
        );
        let da = (a.angle - b.angle + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
            - std::f64::consts::PI;
        assert!(da.abs() < 1e-9, "{a:?} vs {b:?}");
    }
}

#[test]
fn restored_snapshot_replays_bit_for_bit_with_contacts_and_noise() {
    let terrain = terrain();
    let mut sim = Simulator::new(terrain.clone(), SimConfig::default(), 7).unwrap();
    sim.set_state(&task::initial_state(&terrain));
    for k in 0..30 {
        sim.step(&wiggle(k)).unwrap();
    }
    assert!(
        sim.foot_contact().iter().any(|&c| c),
        "the snapshot is taken in contact"
    );
    let snap = sim.snapshot();
    let run = |sim: &mut Simulator| -> Vec<State> {
        (30..90)
            .map(|k| {
                sim.step(&wiggle(k)).unwrap();
                sim.state()
            })
            .collect()
    };
    let first = run(&mut sim);
    sim.restore(&snap);
    let second = run(&mut sim);
    assert_eq!(first, second);
    // A different noise seed really changes the run, so the replay is not trivial.
    sim.restore(&snap);
    sim.reseed_noise(8);
    assert_ne!(run(&mut sim), first);
}

#[test]
fn feet_rest_on_the_ground_and_motor_noise_is_seeded() {
    let terrain = terrain();
    let run = |seed| {
        let mut sim = Simulator::new(terrain.clone(), SimConfig::default(), seed).unwrap();
        sim.set_state(&task::initial_state(&terrain));
        let info = sim.step(&[0.0; ACTION_DIM]).unwrap();
        (info.applied, info.foot_contact)
    };
    let (a, contact) = run(3);
    assert_eq!(run(3).0, a);
    assert_ne!(run(4).0, a);
    assert!(contact[0], "the stance foot touches the ground");
    let sigma = SimConfig::default().motor_noise;
    assert!(a.iter().all(|u| u.abs() < 6.0 * sigma));
}

#[test]
fn a_blow_up_is_an_error_not_a_nan() {
    // A non-finite command is refused before it reaches the physics …
    let mut sim = Simulator::new(terrain(), SimConfig::default(), 0).unwrap();
    let err = sim.step(&[f64::NAN; ACTION_DIM]).unwrap_err();
    assert!(!format!("{err:#}").contains("blew up"), "{err:#}");
    // … and a state that leaves every physical range (the trunk at 10⁵ m/s, from finite
    // inputs) is the simulator's own blow-up error after the step, not a NaN passed on.
    let terrain = terrain();
    let mut sim = Simulator::new(terrain.clone(), SimConfig::default(), 0).unwrap();
    let mut state = task::initial_state(&terrain);
    state[NQ] = 1e5;
    sim.set_state(&state);
    let err = sim.step(&[0.0; ACTION_DIM]).unwrap_err();
    assert!(format!("{err:#}").contains("blew up at step 1"), "{err:#}");
}
