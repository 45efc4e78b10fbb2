//! Reading an [`ArmModel`] from a URDF: the serial chain, fixed joints folded, other joints locked.
//!
//! A URDF is a tree of links joined by joints. The arm model needs a *serial chain* of revolute
//! joints and one rigid body per joint, so the reader:
//!
//! 1. checks the tree: every joint names links that exist, no link has two parent joints, and
//!    exactly one link (the root, the fixed base) has none;
//! 2. picks the chain: the path from the root to the tip link given by [`Chain::ToTip`], or with
//!    [`Chain::Auto`] the path down to the last revolute joint — an error if the tree branches
//!    into two subtrees that both hold revolute joints (two arms, or an arm and a pan-tilt head),
//!    since then the chain is a choice the caller must make;
//! 3. makes the revolute and continuous joints on that path the N degrees of freedom, in chain
//!    order; **every other joint** — fixed, prismatic (gripper fingers), revolute joints off the
//!    chain, floating or planar — is *locked at zero* and treated as fixed, its child link joined
//!    rigidly to the link it hangs from (as Pinocchio's `buildReducedModel` does at q = 0);
//! 4. folds each link into the body of the nearest degree of freedom above it (or into the fixed
//!    base): its `<inertial>` (mass, centre of mass, rotational inertia in the `<inertial><origin>`
//!    frame) is rotated and shifted into that body's frame and added, with the parallel-axis
//!    theorem ([`SpatialInertia`]); the fixed transforms between a body and the next revolute
//!    joint are composed into that joint's tree transform.
//!
//! Meshes, visuals, collisions, `<dynamics>` and `<mimic>` are ignored (a mimic joint off the chain
//! is locked like any other). Checked, with one typed error each: the file can be read, the XML is
//! a URDF, masses are finite and non-negative, a link with mass has a positive-definite inertia and
//! a link without mass has none, every degree of freedom moves a body with mass and a
//! positive-definite inertia (which makes M(q) positive definite at every q), axes are non-zero and
//! limits ordered. The triangle inequality of the principal moments is not checked (nor is it by
//! Pinocchio).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector3};
use urdf_rs::JointType;

use crate::model::{ArmModel, Body, DEFAULT_GRAVITY_M_PER_S2, JointInfo, JointLimits};
use crate::spatial::{SpatialInertia, Transform};

/// Which chain of the URDF's tree becomes the arm.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum Chain {
    /// The one chain from the root down to the last revolute joint; an error if the tree branches
    /// into two subtrees that both contain revolute joints.
    #[default]
    Auto,
    /// The chain from the root to this link; every joint off the path is locked.
    ToTip(String),
}

/// Why a URDF could not become an [`ArmModel`]. Every variant names the element at fault.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The file could not be read.
    #[error("cannot read the URDF {}: {source}", path.display())]
    Read {
        /// The path as given.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The text is not valid XML or not a URDF urdf-rs can parse.
    #[error("not a valid URDF: {source}")]
    Parse {
        /// The parser's error.
        #[source]
        source: urdf_rs::UrdfError,
    },
    /// A joint names a parent or child link that the URDF does not define.
    #[error("joint {joint:?} refers to link {link:?}, which the URDF does not define")]
    UnknownLink {
        /// The joint.
        joint: String,
        /// The missing link.
        link: String,
    },
    /// A link is the child of two joints (the links do not form a tree).
    #[error("link {link:?} is the child of more than one joint ({first:?}, {second:?})")]
    SeveralParents {
        /// The link.
        link: String,
        /// One parent joint.
        first: String,
        /// Another.
        second: String,
    },
    /// Not exactly one link without a parent joint (several trees, or a cycle).
    #[error("the URDF must have exactly one root link (a link no joint has as child); it has {roots:?}")]
    NotOneRoot {
        /// The links without a parent joint.
        roots: Vec<String>,
    },
    /// Links that cannot be reached from the root (a cycle).
    #[error("links {links:?} cannot be reached from the root link (a cycle of joints)")]
    Unreachable {
        /// Those links.
        links: Vec<String>,
    },
    /// The tip link given by [`Chain::ToTip`] is not in the URDF.
    #[error("tip link {tip:?} is not a link of the URDF")]
    UnknownTip {
        /// The name asked for.
        tip: String,
    },
    /// [`Chain::Auto`] met a branching: more than one child subtree holds revolute joints.
    #[error("the tree branches at link {link:?} into {branches:?}, each with revolute joints: choose a tip link")]
    BranchingChain {
        /// Where it branches.
        link: String,
        /// The child links of the branches that hold revolute joints.
        branches: Vec<String>,
    },
    /// No revolute or continuous joint between the root and the tip.
    #[error("no revolute or continuous joint on the chain from {root:?} to {tip:?}")]
    NoRevoluteJoint {
        /// The root link.
        root: String,
        /// The tip link.
        tip: String,
    },
    /// A mass that is negative or not a finite number.
    #[error("link {link:?} has mass {mass_kg} kg: a mass must be finite and non-negative")]
    InvalidMass {
        /// The link.
        link: String,
        /// Its mass (kg).
        mass_kg: f64,
    },
    /// A rotational inertia that is not positive definite (or a massless link with inertia).
    #[error("link {link:?}: {reason}")]
    InvalidInertia {
        /// The link.
        link: String,
        /// What is wrong.
        reason: String,
    },
    /// A revolute joint whose `<limit>` effort or velocity is not a finite number > 0 (the URDF
    /// requires both; 0 would silently mean "no limit" or "no authority").
    #[error(
        "joint {joint:?}: <limit> effort {effort_nm} Nm and velocity {velocity_rad_per_s} rad/s must both be finite and > 0 (a revolute joint's rating)"
    )]
    InvalidRating {
        /// The joint.
        joint: String,
        /// Its effort (Nm).
        effort_nm: f64,
        /// Its velocity (rad/s).
        velocity_rad_per_s: f64,
    },
    /// A degree of freedom moves nothing with mass (M(q) would be singular).
    #[error(
        "joint {joint:?} moves a body without mass or with a singular inertia (mass {mass_kg} kg): M(q) would be singular"
    )]
    MasslessBody {
        /// The joint.
        joint: String,
        /// The folded body's mass (kg).
        mass_kg: f64,
    },
    /// A joint axis of zero length or with non-finite components.
    #[error("joint {joint:?} has axis {axis:?}, which has no direction")]
    InvalidAxis {
        /// The joint.
        joint: String,
        /// The axis as given.
        axis: [f64; 3],
    },
    /// A revolute joint whose lower limit is above its upper limit.
    #[error("joint {joint:?} has lower limit {lower_rad} rad above its upper limit {upper_rad} rad")]
    InvalidLimits {
        /// The joint.
        joint: String,
        /// Lower limit (rad).
        lower_rad: f64,
        /// Upper limit (rad).
        upper_rad: f64,
    },
    /// A non-finite number in an origin.
    #[error("{element} has a non-finite origin")]
    NonFinite {
        /// "joint NAME" or "link NAME".
        element: String,
    },
}

impl ArmModel {
    /// Read the URDF file at `path` and build the model of `chain` (gravity 9.81 m/s² along −z of
    /// the root link; change it with [`ArmModel::with_gravity_magnitude`]).
    pub fn from_urdf_file(path: impl AsRef<Path>, chain: &Chain) -> Result<ArmModel, LoadError> {
        let path = path.as_ref();
        // A regular file within a bound (a FIFO or /dev/zero named as the URDF is refused).
        let text = flexjoint_files::read_bounded_to_string(path, flexjoint_files::MAX_URDF_BYTES)
            .map_err(|source| LoadError::Read { path: path.to_path_buf(), source })?;
        Self::from_urdf_str(&text, chain)
    }

    /// Build the model of `chain` from URDF text.
    pub fn from_urdf_str(xml: &str, chain: &Chain) -> Result<ArmModel, LoadError> {
        let robot = urdf_rs::read_from_string(xml).map_err(|source| LoadError::Parse { source })?;
        build(&robot, chain)
    }
}

fn is_dof(t: &JointType) -> bool {
    matches!(t, JointType::Revolute | JointType::Continuous)
}

fn origin(pose: &urdf_rs::Pose, element: impl FnOnce() -> String) -> Result<Transform, LoadError> {
    if pose.xyz.iter().chain(pose.rpy.iter()).all(|v| v.is_finite()) {
        Ok(Transform::from_xyz_rpy(pose.xyz.0, pose.rpy.0))
    } else {
        Err(LoadError::NonFinite { element: element() })
    }
}

/// Positive definiteness of a symmetric 3x3 matrix by Sylvester's criterion.
fn positive_definite(i: &Matrix3<f64>) -> bool {
    let m1 = i[(0, 0)];
    let m2 = i[(0, 0)] * i[(1, 1)] - i[(0, 1)] * i[(1, 0)];
    let m3 = i.determinant();
    m1 > 0.0 && m2 > 0.0 && m3 > 0.0
}

/// A link's inertial in its own frame, validated.
fn link_inertia(link: &urdf_rs::Link) -> Result<SpatialInertia, LoadError> {
    let inertial = &link.inertial;
    let mass = inertial.mass.value;
    if !(mass.is_finite() && mass >= 0.0) {
        return Err(LoadError::InvalidMass { link: link.name.clone(), mass_kg: mass });
    }
    let t = &inertial.inertia;
    let i = Matrix3::new(t.ixx, t.ixy, t.ixz, t.ixy, t.iyy, t.iyz, t.ixz, t.iyz, t.izz);
    if i.iter().any(|v| !v.is_finite()) {
        return Err(LoadError::InvalidInertia { link: link.name.clone(), reason: "non-finite inertia".into() });
    }
    if mass == 0.0 {
        // A massless link is a frame (a flange, a tool centre point): no inertia either.
        if i.iter().any(|&v| v != 0.0) {
            return Err(LoadError::InvalidInertia {
                link: link.name.clone(),
                reason: "zero mass with non-zero inertia".into(),
            });
        }
        return Ok(SpatialInertia::ZERO);
    }
    if !positive_definite(&i) {
        return Err(LoadError::InvalidInertia {
            link: link.name.clone(),
            reason: format!(
                "inertia (ixx {}, ixy {}, ixz {}, iyy {}, iyz {}, izz {}) kg m^2 is not positive definite",
                t.ixx, t.ixy, t.ixz, t.iyy, t.iyz, t.izz
            ),
        });
    }
    // A rigid body's principal moments obey the triangle inequality (I1 <= I2 + I3, each way:
    // I1 + I2 - I3 = 2 ∫ z² dm >= 0); a tensor that breaks it is positive definite but no body's.
    let mut p = i.symmetric_eigenvalues();
    p.as_mut_slice().sort_by(f64::total_cmp);
    if p[2] > (p[0] + p[1]) * (1.0 + 1e-9) {
        return Err(LoadError::InvalidInertia {
            link: link.name.clone(),
            reason: format!(
                "inertia (ixx {}, iyy {}, izz {}; principal {:.4e}, {:.4e}, {:.4e}) kg m^2 breaks the triangle inequality ({:.4e} > {:.4e} + {:.4e}): no rigid body has it",
                t.ixx, t.iyy, t.izz, p[0], p[1], p[2], p[2], p[0], p[1]
            ),
        });
    }
    let frame = origin(&inertial.origin, || format!("link {:?} (inertial)", link.name))?;
    // The inertia tensor is given about the centre of mass in the rotated <inertial><origin> axes.
    let i_com = frame.rot * i * frame.rot.transpose();
    Ok(SpatialInertia::from_com(mass, frame.pos, i_com))
}

fn build(robot: &urdf_rs::Robot, chain: &Chain) -> Result<ArmModel, LoadError> {
    let link_index: HashMap<&str, usize> = robot.links.iter().enumerate().map(|(i, l)| (l.name.as_str(), i)).collect();
    let nl = robot.links.len();
    // parent_joint[link] = index of the joint whose child it is.
    let mut parent_joint: Vec<Option<usize>> = vec![None; nl];
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); nl]; // joints per parent link
    for (j, joint) in robot.joints.iter().enumerate() {
        let find = |name: &str| {
            link_index
                .get(name)
                .copied()
                .ok_or_else(|| LoadError::UnknownLink { joint: joint.name.clone(), link: name.to_string() })
        };
        let p = find(&joint.parent.link)?;
        let c = find(&joint.child.link)?;
        if let Some(other) = parent_joint[c] {
            return Err(LoadError::SeveralParents {
                link: joint.child.link.clone(),
                first: robot.joints[other].name.clone(),
                second: joint.name.clone(),
            });
        }
        parent_joint[c] = Some(j);
        children[p].push(j);
    }
    let roots: Vec<usize> = (0..nl).filter(|&l| parent_joint[l].is_none()).collect();
    if roots.len() != 1 {
        return Err(LoadError::NotOneRoot { roots: roots.iter().map(|&l| robot.links[l].name.clone()).collect() });
    }
    let root = roots[0];
    // Depth-first order from the root; anything not reached hangs in a cycle.
    let mut order = Vec::with_capacity(nl);
    let mut stack = vec![root];
    while let Some(l) = stack.pop() {
        order.push(l);
        for &j in children[l].iter().rev() {
            stack.push(link_index[robot.joints[j].child.link.as_str()]);
        }
    }
    if order.len() != nl {
        let mut seen = vec![false; nl];
        order.iter().for_each(|&l| seen[l] = true);
        return Err(LoadError::Unreachable {
            links: (0..nl).filter(|&l| !seen[l]).map(|l| robot.links[l].name.clone()).collect(),
        });
    }
    let child_of = |j: usize| link_index[robot.joints[j].child.link.as_str()];

    // The path of joints from the root to the tip.
    let path: Vec<usize> = match chain {
        Chain::ToTip(tip) => {
            let mut l = *link_index.get(tip.as_str()).ok_or_else(|| LoadError::UnknownTip { tip: tip.clone() })?;
            let mut p = Vec::new();
            while let Some(j) = parent_joint[l] {
                p.push(j);
                l = link_index[robot.joints[j].parent.link.as_str()];
            }
            p.reverse();
            p
        }
        Chain::Auto => {
            // Revolute joints in each link's subtree (children come after parents in `order`).
            let mut dofs_below = vec![0usize; nl];
            for &l in order.iter().rev() {
                dofs_below[l] = children[l]
                    .iter()
                    .map(|&j| dofs_below[child_of(j)] + usize::from(is_dof(&robot.joints[j].joint_type)))
                    .sum();
            }
            let mut p = Vec::new();
            let mut l = root;
            loop {
                let with_dofs: Vec<usize> = children[l]
                    .iter()
                    .copied()
                    .filter(|&j| dofs_below[child_of(j)] + usize::from(is_dof(&robot.joints[j].joint_type)) > 0)
                    .collect();
                match with_dofs.as_slice() {
                    [] => break,
                    [j] => {
                        p.push(*j);
                        l = child_of(*j);
                    }
                    _ => {
                        return Err(LoadError::BranchingChain {
                            link: robot.links[l].name.clone(),
                            branches: with_dofs.iter().map(|&j| robot.joints[j].child.link.clone()).collect(),
                        });
                    }
                }
            }
            p
        }
    };
    let tip_link = path.last().map_or(root, |&j| child_of(j));
    let mut dof_number: Vec<Option<usize>> = vec![None; robot.joints.len()];
    let mut n = 0;
    for &j in &path {
        if is_dof(&robot.joints[j].joint_type) {
            dof_number[j] = Some(n);
            n += 1;
        }
    }
    if n == 0 {
        return Err(LoadError::NoRevoluteJoint {
            root: robot.links[root].name.clone(),
            tip: robot.links[tip_link].name.clone(),
        });
    }

    // Fold: each link belongs to body 0 (base) or body k (k-th DOF, 1-based); its pose in that
    // body's frame composes the origins of the locked/fixed joints in between.
    let mut body_of = vec![0usize; nl];
    let mut pose_in_body = vec![Transform::IDENTITY; nl];
    let mut inertia = vec![SpatialInertia::ZERO; n + 1];
    let mut trees = vec![Transform::IDENTITY; n];
    let mut joints_info: Vec<Option<JointInfo>> = vec![None; n];
    let mut locked = Vec::new();
    let mut body_axes = vec![Vector3::zeros(); n];
    for &l in &order {
        if let Some(j) = parent_joint[l] {
            let joint = &robot.joints[j];
            let p = link_index[joint.parent.link.as_str()];
            let o = origin(&joint.origin, || format!("joint {:?}", joint.name))?;
            let in_parent_body = pose_in_body[p].compose(&o);
            match dof_number[j] {
                Some(k) => {
                    let a = Vector3::from(joint.axis.xyz.0);
                    let norm = a.norm();
                    if !(norm.is_finite() && norm > 0.0) {
                        return Err(LoadError::InvalidAxis { joint: joint.name.clone(), axis: joint.axis.xyz.0 });
                    }
                    let continuous = joint.joint_type == JointType::Continuous;
                    let lim = &joint.limit;
                    let limits = if continuous {
                        JointLimits {
                            lower_rad: f64::NEG_INFINITY,
                            upper_rad: f64::INFINITY,
                            effort_nm: lim.effort,
                            velocity_rad_per_s: lim.velocity,
                        }
                    } else {
                        if lim.lower > lim.upper || lim.lower.is_nan() || lim.upper.is_nan() {
                            return Err(LoadError::InvalidLimits {
                                joint: joint.name.clone(),
                                lower_rad: lim.lower,
                                upper_rad: lim.upper,
                            });
                        }
                        let rated = |v: f64| v.is_finite() && v > 0.0;
                        if !(rated(lim.effort) && rated(lim.velocity)) {
                            return Err(LoadError::InvalidRating {
                                joint: joint.name.clone(),
                                effort_nm: lim.effort,
                                velocity_rad_per_s: lim.velocity,
                            });
                        }
                        JointLimits {
                            lower_rad: lim.lower,
                            upper_rad: lim.upper,
                            effort_nm: lim.effort,
                            velocity_rad_per_s: lim.velocity,
                        }
                    };
                    trees[k] = in_parent_body;
                    body_axes[k] = a / norm;
                    joints_info[k] = Some(JointInfo {
                        name: joint.name.clone(),
                        child_link: joint.child.link.clone(),
                        continuous,
                        axis: a / norm,
                        limits,
                    });
                    body_of[l] = k + 1;
                    pose_in_body[l] = Transform::IDENTITY;
                }
                None => {
                    if joint.joint_type != JointType::Fixed {
                        locked.push(joint.name.clone());
                    }
                    body_of[l] = body_of[p];
                    pose_in_body[l] = in_parent_body;
                }
            }
        }
        let li = link_inertia(&robot.links[l])?;
        let b = body_of[l];
        inertia[b] = inertia[b].add(&pose_in_body[l].inertia_to_parent(&li));
    }

    // The tip link lies on the path after the last degree of freedom: it belongs to the last body.
    debug_assert_eq!(body_of[tip_link], n, "the tip link is part of the last body");
    let tip_offset = pose_in_body[tip_link];
    let mut bodies = Vec::with_capacity(n);
    let mut joints = Vec::with_capacity(n);
    for (k, info) in joints_info.into_iter().enumerate() {
        let info = info.expect("every DOF joint lies on the path and was visited");
        let body = &inertia[k + 1];
        let ok = body.mass > 0.0 && body.inertia_about_com().is_some_and(|i| positive_definite(&i));
        if !ok {
            return Err(LoadError::MasslessBody { joint: info.name, mass_kg: body.mass });
        }
        bodies.push(Body::new(trees[k], body_axes[k], *body));
        joints.push(info);
    }
    Ok(ArmModel {
        name: robot.name.clone(),
        root_link: robot.links[root].name.clone(),
        tip_link: robot.links[tip_link].name.clone(),
        bodies,
        joints,
        locked_joints: locked,
        gravity_m_per_s2: Vector3::new(0.0, 0.0, -DEFAULT_GRAVITY_M_PER_S2),
        tip_offset,
    })
}
