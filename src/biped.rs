//! The planar biped: the 7-link, 9-degree-of-freedom model of SIMBICON's 2D applet,
//! its state layout, and its forward kinematics.
//!
//! Conventions: x forward (the walking direction), y up, angles counter-clockwise
//! positive. The trunk's frame has its origin at the trunk's centre of mass, 0.24 m
//! above the hip joint, with the trunk pointing up (+y). (Rapier treats a free
//! multibody root's velocity as the velocity of its centre of mass, so the root's
//! frame must sit there for the generalized velocities to be the time derivatives of
//! the coordinates.) Each leg link's frame has its origin at its proximal joint with the link
//! hanging down (−y) when its joint angle is zero. A joint angle is the child link's
//! angle minus the parent's, so a positive hip angle swings the thigh forward and a
//! negative knee angle is flexion. The foot's frame sits at the ankle with the sole
//! horizontal when the shin is vertical and the ankle angle is zero.
//!
//! # The model
//!
//! Seven links with the masses, inertias and lengths of SIMBICON's 2D applet (trunk 70 kg,
//! thighs 5 kg, shins 4 kg, feet 1 kg: 90 kg), six revolute joints with limits (hip
//! −1.6…2.0 rad, knee −2.6…0, ankle −1…1) and torque limits (hips and knees 400 N·m,
//! ankles 200 N·m). The state is exactly 9 generalized positions — trunk x, y (of its
//! centre of mass), trunk angle, left hip, knee, ankle, right hip, knee, ankle — and their
//! 9 velocities ([`State`]).

use serde::{Deserialize, Serialize};

/// Generalized positions: trunk x, y (of its centre of mass), trunk angle, and 6 joint angles.
pub const NQ: usize = 9;
/// The full state: [`NQ`] positions followed by their [`NQ`] velocities.
pub const STATE_DIM: usize = 2 * NQ;
/// One torque per joint.
pub const ACTION_DIM: usize = 6;

/// The full 18-dimensional state `[q; q̇]`, see [`NQ`].
pub type State = [f64; STATE_DIM];
/// Joint torques in N·m, in [`JOINT_NAMES`] order.
pub type Action = [f64; ACTION_DIM];

/// Index of the trunk's horizontal position in the state.
pub const X: usize = 0;
/// Index of the trunk's height (of its centre of mass) in the state.
pub const Y: usize = 1;
/// Index of the trunk's world angle in the state.
pub const ANGLE: usize = 2;

/// The joints, in state and action order (state index = 3 + action index).
pub const JOINT_NAMES: [&str; ACTION_DIM] = [
    "left hip",
    "left knee",
    "left ankle",
    "right hip",
    "right knee",
    "right ankle",
];

/// A leg: the index of its hip in the action vector is `3 * leg as usize`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Leg {
    Left = 0,
    Right = 1,
}

impl Leg {
    pub const BOTH: [Leg; 2] = [Leg::Left, Leg::Right];

    pub fn other(self) -> Leg {
        match self {
            Leg::Left => Leg::Right,
            Leg::Right => Leg::Left,
        }
    }

    /// Action index of this leg's hip, knee or ankle.
    pub fn joint(self, joint: Joint) -> usize {
        3 * self as usize + joint as usize
    }
}

/// A joint of a leg.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Joint {
    Hip = 0,
    Knee = 1,
    Ankle = 2,
}

/// The links, in the order the simulator creates them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Link {
    Trunk = 0,
    LeftThigh = 1,
    LeftShin = 2,
    LeftFoot = 3,
    RightThigh = 4,
    RightShin = 5,
    RightFoot = 6,
}

pub const NUM_LINKS: usize = 7;

impl Link {
    pub const ALL: [Link; NUM_LINKS] = [
        Link::Trunk,
        Link::LeftThigh,
        Link::LeftShin,
        Link::LeftFoot,
        Link::RightThigh,
        Link::RightShin,
        Link::RightFoot,
    ];

    /// The link's physical parameters (SIMBICON's 2D model).
    pub fn spec(self) -> LinkSpec {
        match self {
            Link::Trunk => TRUNK,
            Link::LeftThigh | Link::RightThigh => THIGH,
            Link::LeftShin | Link::RightShin => SHIN,
            Link::LeftFoot | Link::RightFoot => FOOT,
        }
    }

    pub fn foot(leg: Leg) -> Link {
        match leg {
            Leg::Left => Link::LeftFoot,
            Leg::Right => Link::RightFoot,
        }
    }

    pub fn is_foot(self) -> bool {
        matches!(self, Link::LeftFoot | Link::RightFoot)
    }
}

/// Mass properties and collision shape of one link, in the link's own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkSpec {
    pub mass: f64,
    /// Rotational inertia about the centre of mass, kg·m².
    pub inertia: f64,
    /// Centre of mass in the link frame.
    pub com: [f64; 2],
    /// Centre of the box collider in the link frame.
    pub shape_center: [f64; 2],
    /// Half-extents of the box collider.
    pub half_extents: [f64; 2],
}

pub const TRUNK_LENGTH: f64 = 0.48;
/// The hip joint in the trunk's frame: the trunk's centre of mass is 0.24 m above it.
pub const HIP: [f64; 2] = [0.0, -0.24];
pub const THIGH_LENGTH: f64 = 0.45;
pub const SHIN_LENGTH: f64 = 0.45;
/// Foot geometry in the foot frame (origin at the ankle): heel 4 cm behind, toe 12 cm
/// ahead, sole 4 cm below.
pub const HEEL: [f64; 2] = [-0.04, -0.04];
pub const TOE: [f64; 2] = [0.12, -0.04];

const TRUNK: LinkSpec = LinkSpec {
    mass: 70.0,
    inertia: 1.475,
    com: [0.0, 0.0],
    shape_center: [0.0, 0.0],
    half_extents: [0.1, 0.24],
};
const THIGH: LinkSpec = LinkSpec {
    mass: 5.0,
    inertia: 0.0885,
    com: [0.0, -0.225],
    shape_center: [0.0, -0.225],
    half_extents: [0.04, 0.18],
};
const SHIN: LinkSpec = LinkSpec {
    mass: 4.0,
    inertia: 0.0696,
    com: [0.0, -0.225],
    shape_center: [0.0, -0.225],
    half_extents: [0.035, 0.18],
};
const FOOT: LinkSpec = LinkSpec {
    mass: 1.0,
    inertia: 0.01,
    com: [0.04, -0.02],
    shape_center: [0.04, -0.02],
    half_extents: [0.08, 0.02],
};

/// Total mass, 90 kg.
pub fn total_mass() -> f64 {
    Link::ALL.iter().map(|l| l.spec().mass).sum()
}

/// Joint angle limits in radians, per joint of a leg (hip, knee, ankle).
pub const JOINT_LIMITS: [[f64; 2]; 3] = [[-1.6, 2.0], [-2.6, 0.0], [-1.0, 1.0]];
/// Torque limits in N·m, per joint of a leg (hip, knee, ankle).
pub const TORQUE_LIMITS: [f64; 3] = [400.0, 400.0, 200.0];

/// The torque limit of each action entry.
pub fn torque_limit(i: usize) -> f64 {
    TORQUE_LIMITS[i % 3]
}

/// The point whose height above the ground is the reward's `p_y`: on the trunk's axis,
/// this far above the hip joint. SIMBICON's model has no head; the point sits where a head
/// would, chosen so the demonstrator's jog holds it near the paper's 1.5 m.
pub const HEAD_HEIGHT: f64 = 0.60;

/// A rigid-body pose in the plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub angle: f64,
}

impl Pose {
    /// World coordinates of a point given in this pose's frame.
    pub fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.angle.sin_cos();
        [self.x + c * p[0] - s * p[1], self.y + s * p[0] + c * p[1]]
    }
}

/// The world pose of every link for generalized positions `q` (forward kinematics).
pub fn link_poses(q: &[f64]) -> [Pose; NUM_LINKS] {
    let trunk = Pose {
        x: q[X],
        y: q[Y],
        angle: q[ANGLE],
    };
    let mut poses = [trunk; NUM_LINKS];
    let [hx, hy] = trunk.apply(HIP);
    for leg in Leg::BOTH {
        let j = |joint| q[3 + leg.joint(joint)];
        let thigh = Pose {
            x: hx,
            y: hy,
            angle: trunk.angle + j(Joint::Hip),
        };
        let [kx, ky] = thigh.apply([0.0, -THIGH_LENGTH]);
        let shin = Pose {
            x: kx,
            y: ky,
            angle: thigh.angle + j(Joint::Knee),
        };
        let [ax, ay] = shin.apply([0.0, -SHIN_LENGTH]);
        let foot = Pose {
            x: ax,
            y: ay,
            angle: shin.angle + j(Joint::Ankle),
        };
        let base = 1 + 3 * leg as usize;
        poses[base] = thigh;
        poses[base + 1] = shin;
        poses[base + 2] = foot;
    }
    poses
}

/// Named points of the body in world coordinates, for features, rendering and checks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Skeleton {
    pub links: [Pose; NUM_LINKS],
    pub hip: [f64; 2],
    pub head: [f64; 2],
    pub knee: [[f64; 2]; 2],
    pub ankle: [[f64; 2]; 2],
    pub heel: [[f64; 2]; 2],
    pub toe: [[f64; 2]; 2],
    /// Centre of the sole, per foot.
    pub sole: [[f64; 2]; 2],
    /// Whole-body centre of mass.
    pub com: [f64; 2],
}

impl Skeleton {
    pub fn new(q: &[f64]) -> Self {
        let links = link_poses(q);
        let per_leg = |f: &dyn Fn(usize) -> [f64; 2]| [f(0), f(1)];
        let shin = |l: usize| links[2 + 3 * l];
        let foot = |l: usize| links[3 + 3 * l];
        let mut com = [0.0; 2];
        for (pose, link) in links.iter().zip(Link::ALL) {
            let spec = link.spec();
            let c = pose.apply(spec.com);
            com[0] += spec.mass * c[0];
            com[1] += spec.mass * c[1];
        }
        let m = total_mass();
        Self {
            links,
            hip: links[0].apply(HIP),
            head: links[0].apply([HIP[0], HIP[1] + HEAD_HEIGHT]),
            knee: per_leg(&|l| [shin(l).x, shin(l).y]),
            ankle: per_leg(&|l| [foot(l).x, foot(l).y]),
            heel: per_leg(&|l| foot(l).apply(HEEL)),
            toe: per_leg(&|l| foot(l).apply(TOE)),
            sole: per_leg(&|l| foot(l).apply([0.5 * (HEEL[0] + TOE[0]), HEEL[1]])),
            com: [com[0] / m, com[1] / m],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_has_simbicon_mass_and_standing_height() {
        assert_eq!(total_mass(), 90.0);
        let q = [0.0; NQ];
        let s = Skeleton::new(&q);
        // Straight legs: the sole is thigh + shin + 4 cm below the hip.
        assert!((s.sole[0][1] - s.hip[1] + 0.94).abs() < 1e-12);
        assert!((s.hip[1] + 0.24).abs() < 1e-12);
        assert!((s.toe[1][0] - 0.12).abs() < 1e-12);
        assert!((s.head[1] - s.hip[1] - HEAD_HEIGHT).abs() < 1e-12);
        // The whole-body centre of mass of the straight pose, by hand.
        let legs = 2.0 * (5.0 * -0.225 + 4.0 * -0.675 + 1.0 * -0.92);
        assert!((s.com[1] - (s.hip[1] + (70.0 * 0.24 + legs) / 90.0)).abs() < 1e-12);
    }

    #[test]
    fn a_positive_hip_angle_swings_the_leg_forward_and_negative_knee_flexes() {
        let mut q = [0.0; NQ];
        q[3 + Leg::Left.joint(Joint::Hip)] = 0.5;
        let s = Skeleton::new(&q);
        assert!(s.knee[0][0] > 0.0 && s.knee[1][0].abs() < 1e-12);
        q[3 + Leg::Left.joint(Joint::Hip)] = 0.0;
        q[3 + Leg::Left.joint(Joint::Knee)] = -0.5;
        let s = Skeleton::new(&q);
        assert!(
            s.ankle[0][0] < 0.0,
            "flexed knee puts the ankle behind the knee"
        );
    }
}
