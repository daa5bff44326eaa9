//! The physics: the biped of [`crate::biped`] on a [`Terrain`], simulated with rapier2d.
//!
//! The biped is one rapier multibody (reduced coordinates) whose root, the trunk, is
//! free: its generalized coordinates are exactly the 9 of the paper (trunk x, y, angle
//! and 6 joint angles), so the 18-dimensional state can be read and written exactly.
//! Only the links' box colliders touch the ground; the links never touch each other.
//!
//! Time: the controller acts every [`SimConfig::control_dt`] (0.01 s, so a 700-step
//! trial lasts 7 s) and its torques are held for [`SimConfig::substeps`] physics steps.
//! Gaussian motor noise with its own seeded generator is added to the commanded torques
//! once per control step, then the sum is clamped to the joint's torque limit.
//!
//! # Time and noise
//!
//! The controller acts every 0.01 s (700 steps = 7 s); its torques are held for 2 rapier
//! steps of 5 ms, each solved with rapier's 4 internal substeps. Passive joint damping of
//! 0.5 N·m·s/rad is integrated implicitly by rapier. Motor noise is Gaussian, 10 N·m
//! standard deviation on every joint, drawn once per control step from the simulator's own
//! seeded generator (part of every snapshot, so a restored snapshot replays the same
//! noise), added to the commanded torques, then clamped to the torque limits. Only box
//! colliders touch the ground; a non-foot link touching it is a fall.
//!
//! rapier is deterministic: the same snapshot and the same torques give the same next
//! state to the last bit, which is what lets a resumed run replay its samples exactly and
//! DDP take finite differences through restored snapshots.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{Result, bail, ensure};
use rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
use rand_distr::{Distribution, StandardNormal};
use rapier2d_f64::prelude::*;
use serde::{Deserialize, Serialize};

use crate::biped::{
    self, ACTION_DIM, Action, JOINT_LIMITS, Leg, Link, NQ, NUM_LINKS, STATE_DIM, State, link_poses,
};
use crate::terrain::Terrain;

/// Control steps taken by every simulator of this process, restored snapshots or not.
static CONTROL_STEPS: AtomicU64 = AtomicU64::new(0);

/// The control steps every simulator in this process has taken so far: what an algorithm
/// spent in simulation (DDP's finite differences and line searches, say) is the change
/// across it, with nothing else simulating meanwhile.
pub fn control_steps_taken() -> u64 {
    CONTROL_STEPS.load(Ordering::Relaxed)
}

/// Physics settings. Every field has a default; a config file may override any of them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Seconds between two controller decisions.
    pub control_dt: f64,
    /// Physics steps per control step (collision detection runs once per physics step).
    pub substeps: usize,
    /// Rapier's solver substeps within each physics step.
    pub solver_iterations: usize,
    /// Standard deviation of the Gaussian noise added to each commanded torque, N·m.
    pub motor_noise: f64,
    /// Coulomb friction coefficient between the feet and the ground.
    pub friction: f64,
    /// Passive viscous joint damping, N·m·s/rad, integrated implicitly by rapier.
    pub joint_damping: f64,
    /// Gravitational acceleration, m/s² (tests switch it off).
    pub gravity: f64,
    /// Whether the ground exists (tests switch it off to check free-flight physics).
    pub ground: bool,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            control_dt: 0.01,
            substeps: 2,
            solver_iterations: 4,
            motor_noise: 10.0,
            friction: 1.0,
            joint_damping: 0.5,
            gravity: 9.81,
            ground: true,
        }
    }
}

impl SimConfig {
    pub fn validate(&self) -> Result<()> {
        ensure!(
            self.control_dt > 0.0 && self.control_dt <= 0.1,
            "sim.control_dt must be in (0, 0.1] s, got {}",
            self.control_dt
        );
        ensure!(
            (1..=100).contains(&self.substeps),
            "sim.substeps must be 1..=100, got {}",
            self.substeps
        );
        ensure!(
            (1..=100).contains(&self.solver_iterations),
            "sim.solver_iterations must be 1..=100, got {}",
            self.solver_iterations
        );
        ensure!(
            self.motor_noise.is_finite() && self.motor_noise >= 0.0,
            "sim.motor_noise must be ≥ 0, got {}",
            self.motor_noise
        );
        ensure!(
            self.friction.is_finite() && self.friction >= 0.0,
            "sim.friction must be ≥ 0, got {}",
            self.friction
        );
        ensure!(
            self.joint_damping.is_finite() && self.joint_damping >= 0.0,
            "sim.joint_damping must be ≥ 0, got {}",
            self.joint_damping
        );
        ensure!(self.gravity.is_finite(), "sim.gravity must be finite");
        Ok(())
    }
}

/// What happened during one control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepInfo {
    /// Whether each foot (left, right) touched the ground at the end of any physics
    /// step of this control step.
    pub foot_contact: [bool; 2],
    /// Whether a link other than a foot touched the ground (a fall).
    pub body_contact: bool,
    /// The torques actually applied: command plus noise, clamped.
    pub applied: Action,
}

/// Everything rapier needs to continue a simulation, plus the noise generator.
#[derive(Clone)]
struct World {
    bodies: RigidBodySet,
    colliders: ColliderSet,
    multibody_joints: MultibodyJointSet,
    impulse_joints: ImpulseJointSet,
    soft_bodies: SoftBodySet,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    ccd: CCDSolver,
    noise: Xoshiro256PlusPlus,
    steps: usize,
    foot_contact: [bool; 2],
}

/// A saved simulator state; [`Simulator::restore`] continues from it bit for bit.
#[derive(Clone)]
pub struct Snapshot(World);

/// The biped on a terrain.
pub struct Simulator {
    terrain: Arc<Terrain>,
    config: SimConfig,
    params: IntegrationParameters,
    pipeline: PhysicsPipeline,
    world: World,
    links: [RigidBodyHandle; NUM_LINKS],
    link_colliders: [ColliderHandle; NUM_LINKS],
    ground: Option<ColliderHandle>,
    multibody: MultibodyIndex,
    /// Index in the generalized coordinates of each link's joint (root: 0..3).
    dof: [usize; NUM_LINKS],
}

const BODY_GROUP: Group = Group::GROUP_1;
const GROUND_GROUP: Group = Group::GROUP_2;

fn vector(p: [f64; 2]) -> Vector {
    Vector::new(p[0], p[1])
}

impl Simulator {
    /// Builds the biped standing upright on the ground at x = 0 (see
    /// [`crate::task::initial_state`] for the state trials start from).
    pub fn new(terrain: Arc<Terrain>, config: SimConfig, noise_seed: u64) -> Result<Self> {
        config.validate()?;
        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        let mut multibody_joints = MultibodyJointSet::new();

        let mut q = [0.0; NQ];
        q[biped::Y] = terrain.height(0.0) + 0.94 + 0.24 + 0.02;
        let poses = link_poses(&q);

        let body_groups =
            InteractionGroups::new(BODY_GROUP, GROUND_GROUP, InteractionTestMode::And);
        let links = std::array::from_fn(|i| {
            let spec = Link::ALL[i].spec();
            let pose = poses[i];
            let body = RigidBodyBuilder::dynamic()
                .pose(Pose::new(Vector::new(pose.x, pose.y), pose.angle))
                .additional_mass_properties(MassProperties::new(
                    vector(spec.com),
                    spec.mass,
                    spec.inertia,
                ))
                .can_sleep(false);
            bodies.insert(body)
        });
        let link_colliders = std::array::from_fn(|i| {
            let link = Link::ALL[i];
            let spec = link.spec();
            let collider = ColliderBuilder::cuboid(spec.half_extents[0], spec.half_extents[1])
                .translation(vector(spec.shape_center))
                .density(0.0)
                .friction(if link.is_foot() { config.friction } else { 0.5 })
                .restitution(0.0)
                .collision_groups(body_groups);
            colliders.insert_with_parent(collider, links[i], &mut bodies)
        });

        // Parent link and the joint's anchor in the parent frame, for each non-root link.
        let anchors = [
            (Link::Trunk, biped::HIP),
            (Link::LeftThigh, [0.0, -biped::THIGH_LENGTH]),
            (Link::LeftShin, [0.0, -biped::SHIN_LENGTH]),
        ];
        for leg in Leg::BOTH {
            for (j, (parent, anchor)) in anchors.iter().enumerate() {
                let parent = if *parent == Link::Trunk {
                    Link::Trunk as usize
                } else {
                    *parent as usize + 3 * leg as usize
                };
                let child = 1 + 3 * leg as usize + j;
                let joint = RevoluteJointBuilder::new()
                    .local_anchor1(vector(*anchor))
                    .local_anchor2(Vector::ZERO)
                    .limits(JOINT_LIMITS[j])
                    .contacts_enabled(false);
                multibody_joints
                    .insert(links[parent], links[child], joint, true)
                    .expect("the biped's joints form a tree");
            }
        }

        let ground = config.ground.then(|| {
            let vertices = terrain.vertices().iter().map(|v| vector(*v)).collect();
            let collider = ColliderBuilder::polyline(vertices, None)
                .friction(config.friction)
                .restitution(0.0)
                .collision_groups(InteractionGroups::new(
                    GROUND_GROUP,
                    BODY_GROUP,
                    InteractionTestMode::And,
                ));
            colliders.insert(collider)
        });

        let multibody = multibody_joints
            .rigid_body_link(links[0])
            .expect("the trunk is the multibody's root")
            .multibody;
        let dof = std::array::from_fn(|i| {
            let link = multibody_joints
                .rigid_body_link(links[i])
                .expect("every link is in the multibody");
            multibody_joints[multibody]
                .link(link.id)
                .expect("link exists")
                .assembly_id()
        });
        let mut params = IntegrationParameters {
            dt: config.control_dt / config.substeps as f64,
            ..IntegrationParameters::default()
        };
        params.length_unit = 1.0;
        params.num_solver_iterations = config.solver_iterations;

        let mut sim = Self {
            terrain,
            config,
            params,
            pipeline: PhysicsPipeline::new(),
            world: World {
                bodies,
                colliders,
                multibody_joints,
                impulse_joints: ImpulseJointSet::new(),
                soft_bodies: SoftBodySet::new(),
                islands: IslandManager::new(),
                broad_phase: BroadPhaseBvh::new(),
                narrow_phase: NarrowPhase::new(),
                ccd: CCDSolver::new(),
                noise: Xoshiro256PlusPlus::seed_from_u64(noise_seed),
                steps: 0,
                foot_contact: [false; 2],
            },
            links,
            link_colliders,
            ground,
            multibody,
            dof,
        };
        let damping = sim.config.joint_damping;
        let mb = sim.multibody_mut();
        for (i, d) in mb.damping_mut().iter_mut().enumerate() {
            *d = if i < 3 { 0.0 } else { damping };
        }
        sim.set_state(&{
            let mut s = [0.0; STATE_DIM];
            s[..NQ].copy_from_slice(&q);
            s
        });
        Ok(sim)
    }

    fn multibody(&self) -> &Multibody {
        &self.world.multibody_joints[self.multibody]
    }

    fn multibody_mut(&mut self) -> &mut Multibody {
        self.world
            .multibody_joints
            .get_multibody_mut(self.multibody)
            .expect("the biped's multibody exists")
    }

    pub fn terrain(&self) -> &Arc<Terrain> {
        &self.terrain
    }

    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// Control steps taken since construction (restored with snapshots).
    pub fn steps(&self) -> usize {
        self.world.steps
    }

    /// Simulated time in seconds.
    pub fn time(&self) -> f64 {
        self.world.steps as f64 * self.config.control_dt
    }

    /// Foot contacts (left, right) seen during the last control step.
    pub fn foot_contact(&self) -> [bool; 2] {
        self.world.foot_contact
    }

    /// Reseeds the motor-noise generator (each trial has its own seed).
    pub fn reseed_noise(&mut self, seed: u64) {
        self.world.noise = Xoshiro256PlusPlus::seed_from_u64(seed);
    }

    /// The 18-dimensional state `[q; q̇]` in the layout of [`crate::biped`].
    pub fn state(&self) -> State {
        let mb = self.multibody();
        let v = mb.generalized_velocity();
        let mut s = [0.0; STATE_DIM];
        let root = mb.link(0).expect("root").joint().coords();
        s[0] = root[0];
        s[1] = root[1];
        s[2] = root[2];
        for i in 1..NUM_LINKS {
            let link = self
                .world
                .multibody_joints
                .rigid_body_link(self.links[i])
                .expect("link");
            s[2 + i] = mb.link(link.id).expect("link").joint().coords()[2];
        }
        for (i, &d) in self.dof.iter().enumerate() {
            if i == 0 {
                s[NQ..NQ + 3].copy_from_slice(&[v[0], v[1], v[2]]);
            } else {
                s[NQ + 2 + i] = v[d];
            }
        }
        s
    }

    /// Sets the 18-dimensional state exactly: [`Self::state`] returns the same numbers.
    /// Contacts and solver warm-start data are left as they are.
    pub fn set_state(&mut self, s: &State) {
        let current = self.state();
        let dof = self.dof;
        let mb = self.multibody_mut();
        // Two displacements, to zero and then to the target, make the coordinates exact
        // (a single `target − current` step would round).
        let mut to_zero = vec![0.0; mb.ndofs()];
        let mut to_target = vec![0.0; mb.ndofs()];
        for k in 0..3 {
            to_zero[k] = -current[k];
            to_target[k] = s[k];
        }
        for (i, &d) in dof.iter().enumerate().skip(1) {
            to_zero[d] = -current[2 + i];
            to_target[d] = s[2 + i];
        }
        mb.apply_displacements(&to_zero);
        mb.apply_displacements(&to_target);
        let mut v = mb.generalized_velocity_mut();
        v[0] = s[NQ];
        v[1] = s[NQ + 1];
        v[2] = s[NQ + 2];
        for (i, &d) in dof.iter().enumerate().skip(1) {
            v[d] = s[NQ + 2 + i];
        }
        let World {
            bodies,
            multibody_joints,
            ..
        } = &mut self.world;
        let mb = multibody_joints
            .get_multibody_mut(self.multibody)
            .expect("the biped's multibody exists");
        mb.forward_kinematics(bodies, false);
        mb.update_rigid_bodies(bodies, true);
    }

    /// Saves everything needed to continue the simulation exactly.
    pub fn snapshot(&self) -> Snapshot {
        Snapshot(self.world.clone())
    }

    /// Returns to a saved state; stepping afterwards reproduces the original run bit for bit.
    pub fn restore(&mut self, snapshot: &Snapshot) {
        self.world.clone_from(&snapshot.0);
    }

    /// Draws the motor noise of one control step.
    fn noisy(&mut self, command: &Action) -> Action {
        let sigma = self.config.motor_noise;
        std::array::from_fn(|i| {
            let noise = if sigma > 0.0 {
                let z: f64 = StandardNormal.sample(&mut self.world.noise);
                sigma * z
            } else {
                0.0
            };
            let limit = biped::torque_limit(i);
            (command[i] + noise).clamp(-limit, limit)
        })
    }

    /// Advances one control step with the commanded joint torques (in
    /// [`biped::JOINT_NAMES`] order). Fails if the simulation blows up.
    pub fn step(&mut self, command: &Action) -> Result<StepInfo> {
        ensure!(
            command.iter().all(|u| u.is_finite()),
            "non-finite torque command {command:?} at step {}",
            self.world.steps
        );
        CONTROL_STEPS.fetch_add(1, Ordering::Relaxed);
        let applied = self.noisy(command);
        let mut torque = [0.0; NUM_LINKS];
        for leg in Leg::BOTH {
            for j in 0..3 {
                let child = 1 + 3 * leg as usize + j;
                let parent = if j == 0 { 0 } else { child - 1 };
                let tau = applied[3 * leg as usize + j];
                torque[child] += tau;
                torque[parent] -= tau;
            }
        }
        for (handle, tau) in self.links.iter().zip(torque) {
            let body = &mut self.world.bodies[*handle];
            body.reset_torques(false);
            body.add_torque(tau, false);
        }

        let gravity = Vector::new(0.0, -self.config.gravity);
        let mut foot_contact = [false; 2];
        let mut body_contact = false;
        for _ in 0..self.config.substeps {
            let w = &mut self.world;
            self.pipeline.step(
                gravity,
                &self.params,
                &mut w.islands,
                &mut w.broad_phase,
                &mut w.narrow_phase,
                &mut w.bodies,
                &mut w.colliders,
                &mut w.impulse_joints,
                &mut w.multibody_joints,
                &mut w.soft_bodies,
                &mut w.ccd,
                &(),
                &(),
            );
            if let Some(ground) = self.ground {
                for (link, &collider) in Link::ALL.iter().zip(&self.link_colliders) {
                    let touching = w
                        .narrow_phase
                        .contact_pair(collider, ground)
                        .is_some_and(|p| p.has_any_active_contact());
                    match link {
                        Link::LeftFoot => foot_contact[0] |= touching,
                        Link::RightFoot => foot_contact[1] |= touching,
                        _ => body_contact |= touching,
                    }
                }
            }
        }
        self.world.steps += 1;
        self.world.foot_contact = foot_contact;
        let s = self.state();
        if !s.iter().all(|x| x.is_finite() && x.abs() < 1e4) {
            bail!(
                "the simulation blew up at step {} (t = {:.2} s): state {:?}",
                self.world.steps,
                self.time(),
                s
            );
        }
        Ok(StepInfo {
            foot_contact,
            body_contact,
            applied,
        })
    }

    /// World poses of the links as rapier holds them (for checks against
    /// [`biped::link_poses`]).
    pub fn rapier_link_poses(&self) -> [biped::Pose; NUM_LINKS] {
        std::array::from_fn(|i| {
            let body = &self.world.bodies[self.links[i]];
            let t = body.translation();
            biped::Pose {
                x: t.x,
                y: t.y,
                angle: body.rotation().angle(),
            }
        })
    }

    /// The action dimension, for controllers that need it.
    pub const ACTION_DIM: usize = ACTION_DIM;
}
