//! The arm in Foxglove's 3D panel (issue #28): every link's frame as `foxglove.FrameTransforms`
//! on `/tf`, and simple geometry on `/arm/scene` (`foxglove.SceneUpdate`: the chain as a line
//! through the joints, a sphere per joint, the tip's reference, the contact plane and the plane's
//! force on the tip as an arrow) — both with the SDK's own protobuf schemas, so the panel shows
//! them without code of ours.
//!
//! **Where it is computed.** In the recording process, from what it records: the plant's true link
//! angles (`/plant/truth.q_rad`) through the logger's own [`ArmModel`] of the config's URDF, and the
//! controller's tip reference (`/controller/state.tip_ref_*_m`). Never in the controller's cycle,
//! and at [`SCENE_RATE_HZ`] (every [`ArmScene::every`]-th truth sample), so the 1 kHz topics stay
//! what they are and the file grows by a few percent.
//!
//! **Frames.** The URDF's root link is the root (the panel's display frame); every moving link's
//! frame, the tip link's and `tip_reference` hang directly under it, with their pose in the root
//! frame at the truth sample's stamp — a flat tree, so every transform's parent is the root itself.
//! The URDF's own geometry is not drawn (the preset's Panda URDF has none): the links are a line
//! through the joint origins.

use flexjoint_arm::{ArmModel, ArmWorkspace, Chain, ContactPlane};
use flexjoint_common::config::Config;
use flexjoint_common::samples::{ControllerState, PlantTruth};
use foxglove::Encode;
use foxglove::messages::{
    ArrowPrimitive, Color, CubePrimitive, FrameTransform, FrameTransforms, LinePrimitive, Point3, Pose, Quaternion,
    SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3,
};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion};

/// The channel of the link frames.
pub const TF_CHANNEL: &str = "/tf";
/// The channel of the arm's geometry.
pub const SCENE_CHANNEL: &str = "/arm/scene";
/// How often the 3D view is updated [Hz] (of the plant's samples).
pub const SCENE_RATE_HZ: f64 = 50.0;
/// The frame of the controller's tip reference.
pub const TIP_REFERENCE_FRAME: &str = "tip_reference";
/// Drawn length of the contact force's arrow per newton [m/N].
pub const ARROW_M_PER_N: f64 = 0.01;

/// A schema the SDK declares: name, encoding, data.
#[derive(Debug, Clone)]
pub struct SdkSchema {
    /// e.g. `foxglove.FrameTransforms`.
    pub name: String,
    /// `protobuf`.
    pub encoding: String,
    /// The binary `FileDescriptorSet`.
    pub data: Vec<u8>,
}

/// The schemas of [`TF_CHANNEL`] and [`SCENE_CHANNEL`], and their message encoding.
pub fn schemas() -> (SdkSchema, SdkSchema, String) {
    let of = |s: foxglove::Schema| SdkSchema { name: s.name, encoding: s.encoding, data: s.data.into_owned() };
    let tf = FrameTransforms::get_schema().expect("the SDK declares foxglove.FrameTransforms");
    let scene = SceneUpdate::get_schema().expect("the SDK declares foxglove.SceneUpdate");
    (of(tf), of(scene), FrameTransforms::get_message_encoding())
}

/// The two channels of the 3D view as a file or the live view declares them: `/tf`, `/arm/scene`.
pub fn channel_specs() -> [flexjoint_common::msg::ChannelSpec; 2] {
    let (tf, scene, encoding) = schemas();
    let spec = |topic: &str, s: SdkSchema| flexjoint_common::msg::ChannelSpec {
        topic: topic.to_owned(),
        schema_name: s.name,
        schema_encoding: s.encoding,
        schema_data: s.data,
        message_encoding: encoding.clone(),
    };
    [spec(TF_CHANNEL, tf), spec(SCENE_CHANNEL, scene)]
}

/// Why the 3D view cannot be made.
#[derive(Debug, thiserror::Error)]
#[error("the 3D view: cannot load the arm from {path}: {message}")]
pub struct SceneError {
    /// The URDF, or the config section at fault (`[plant.contact]`).
    pub path: String,
    /// Why.
    pub message: String,
}

/// The 3D view of a config's arm, fed the recorded samples.
pub struct ArmScene {
    model: ArmModel,
    ws: ArmWorkspace,
    root: String,
    links: Vec<String>,
    plane: Option<ContactPlane>,
    every: u64,
    tip_ref: [f64; 3],
    tf_buf: Vec<u8>,
    scene_buf: Vec<u8>,
}

impl std::fmt::Debug for ArmScene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ArmScene").field("root", &self.root).field("links", &self.links).finish()
    }
}

/// What one update writes: the encoded `/tf` and `/arm/scene` messages.
#[derive(Debug)]
pub struct SceneMessages<'a> {
    /// `foxglove.FrameTransforms`.
    pub tf: &'a [u8],
    /// `foxglove.SceneUpdate`.
    pub scene: &'a [u8],
}

fn vec3(v: &nalgebra::Vector3<f64>) -> Vector3 {
    Vector3 { x: v.x, y: v.y, z: v.z }
}

fn quat(r: &Matrix3<f64>) -> Quaternion {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    Quaternion { x: q.i, y: q.j, z: q.k, w: q.w }
}

fn timestamp(unix_ns: u64) -> Timestamp {
    Timestamp::new(u32::try_from(unix_ns / 1_000_000_000).unwrap_or(u32::MAX), (unix_ns % 1_000_000_000) as u32)
}

const IDENTITY: Quaternion = Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 };

impl ArmScene {
    /// The view of `cfg`'s arm (None without an `[arm]`); the URDF as the stack loads it.
    pub fn new(cfg: &Config) -> Result<Option<Self>, SceneError> {
        let Some(arm) = cfg.arm.as_ref() else { return Ok(None) };
        let xml = flexjoint_files::read_bounded_to_string(
            std::path::Path::new(&arm.urdf),
            16 * flexjoint_files::MAX_CONFIG_BYTES,
        )
        .map_err(|e| SceneError { path: arm.urdf.clone(), message: e.to_string() })?;
        Self::with_urdf(cfg, &xml)
    }

    /// The view of `cfg`'s arm from the URDF text `xml` (a remote logger's: the one the robot
    /// loaded, sent by its bridge).
    pub fn with_urdf(cfg: &Config, xml: &str) -> Result<Option<Self>, SceneError> {
        let Some(arm) = cfg.arm.as_ref() else { return Ok(None) };
        let chain = if arm.tip_link.is_empty() { Chain::Auto } else { Chain::ToTip(arm.tip_link.clone()) };
        let model = ArmModel::from_urdf_str(xml, &chain)
            .map_err(|e| SceneError { path: arm.urdf.clone(), message: e.to_string() })?;
        let plane = (cfg.plant.contact.as_ref())
            .map(ContactPlane::from_params)
            .transpose()
            .map_err(|e| SceneError { path: "[plant.contact]".to_owned(), message: e.to_string() })?;
        let mut links: Vec<String> = model.joints().iter().map(|j| j.child_link.clone()).collect();
        if model.tip_link() != links.last().map_or("", String::as_str) {
            links.push(model.tip_link().to_owned());
        }
        Ok(Some(Self {
            ws: model.workspace(),
            root: model.root_link().to_owned(),
            links,
            plane,
            every: ((1.0 / SCENE_RATE_HZ) / cfg.timing.period_s).round().max(1.0) as u64,
            tip_ref: [0.0; 3],
            tf_buf: Vec::with_capacity(1024),
            scene_buf: Vec::with_capacity(1024),
            model,
        }))
    }

    /// The root frame (the URDF's root link).
    pub fn root(&self) -> &str {
        &self.root
    }

    /// Every `every`-th plant sample is drawn.
    pub fn every(&self) -> u64 {
        self.every
    }

    /// The newest tip reference.
    pub fn on_state(&mut self, s: &ControllerState) {
        self.tip_ref = [s.tip_ref_x_m, s.tip_ref_y_m, s.tip_ref_z_m];
    }

    /// The view at plant sample `t` (stamped `unix_ns`, the time its record carries), if it is one
    /// of the drawn ones and its angles are finite.
    pub fn on_truth(&mut self, t: &PlantTruth, unix_ns: u64) -> Option<SceneMessages<'_>> {
        let n = self.model.dof();
        if !t.seq.is_multiple_of(self.every)
            || t.joint_count as usize != n
            || !t.q_rad[..n].iter().all(|q| q.is_finite())
        {
            return None;
        }
        let stamp = timestamp(unix_ns);
        let poses = self.model.body_poses(&mut self.ws, &t.q_rad[..n]).to_vec();
        let tip = poses[n - 1].compose(self.model.tip_offset());
        let mut frames: Vec<(&str, nalgebra::Vector3<f64>, Quaternion)> =
            poses.iter().zip(&self.links).map(|(p, name)| (name.as_str(), p.pos, quat(&p.rot))).collect();
        if self.links.len() > n {
            frames.push((self.links[n].as_str(), tip.pos, quat(&tip.rot)));
        }
        let tip_ref = nalgebra::Vector3::from(self.tip_ref);
        frames.push((TIP_REFERENCE_FRAME, tip_ref, IDENTITY));
        let tf = FrameTransforms {
            transforms: frames
                .iter()
                .map(|(child, pos, rot)| FrameTransform {
                    timestamp: Some(stamp),
                    parent_frame_id: self.root.clone(),
                    child_frame_id: (*child).to_owned(),
                    translation: Some(vec3(pos)),
                    rotation: Some(*rot),
                })
                .collect(),
        };
        let grey = Color { r: 0.75, g: 0.75, b: 0.78, a: 1.0 };
        let mut points = vec![Point3 { x: 0.0, y: 0.0, z: 0.0 }];
        points.extend(poses.iter().map(|p| Point3 { x: p.pos.x, y: p.pos.y, z: p.pos.z }));
        points.push(Point3 { x: tip.pos.x, y: tip.pos.y, z: tip.pos.z });
        let at =
            |p: &nalgebra::Vector3<f64>, o: Quaternion| Some(Pose { position: Some(vec3(p)), orientation: Some(o) });
        let sphere = |p: &nalgebra::Vector3<f64>, d: f64, color: Color| SpherePrimitive {
            pose: at(p, IDENTITY),
            size: Some(Vector3 { x: d, y: d, z: d }),
            color: Some(color),
        };
        let mut spheres: Vec<SpherePrimitive> = poses.iter().map(|p| sphere(&p.pos, 0.06, grey)).collect();
        spheres.push(sphere(&tip_ref, 0.03, Color { r: 0.1, g: 0.8, b: 0.2, a: 0.8 }));
        let force = nalgebra::Vector3::new(t.contact_force_x_n, t.contact_force_y_n, t.contact_force_z_n);
        let mut arrows = Vec::new();
        if force.norm() > 0.0 {
            // The arrow primitive points along its pose's +x: turn +x onto the force.
            let rot = UnitQuaternion::rotation_between(&nalgebra::Vector3::x(), &force)
                .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), std::f64::consts::PI));
            let length = force.norm() * ARROW_M_PER_N;
            arrows.push(ArrowPrimitive {
                pose: at(&tip.pos, Quaternion { x: rot.i, y: rot.j, z: rot.k, w: rot.w }),
                shaft_length: 0.8 * length,
                shaft_diameter: 0.01,
                head_length: 0.2 * length,
                head_diameter: 0.025,
                color: Some(Color { r: 0.9, g: 0.2, b: 0.1, a: 1.0 }),
            });
        }
        let mut cubes = Vec::new();
        if let Some(plane) = &self.plane {
            // A 1 m x 1 m x 2 mm slab, its top face on the plane, under the tip's start.
            let n = *plane.normal();
            let rot = UnitQuaternion::rotation_between(&nalgebra::Vector3::z(), &n)
                .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&nalgebra::Vector3::x_axis(), std::f64::consts::PI));
            let centre = tip.pos - n * (n.dot(&tip.pos) - plane.offset_m()) - n * 0.001;
            cubes.push(CubePrimitive {
                pose: at(&centre, Quaternion { x: rot.i, y: rot.j, z: rot.k, w: rot.w }),
                size: Some(Vector3 { x: 1.0, y: 1.0, z: 0.002 }),
                color: Some(Color { r: 0.3, g: 0.5, b: 0.9, a: 0.4 }),
            });
        }
        let scene = SceneUpdate {
            deletions: Vec::new(),
            entities: vec![SceneEntity {
                timestamp: Some(stamp),
                frame_id: self.root.clone(),
                id: "arm".to_owned(),
                lifetime: None,
                frame_locked: false,
                metadata: Vec::new(),
                arrows,
                cubes,
                spheres,
                cylinders: Vec::new(),
                lines: vec![LinePrimitive {
                    r#type: foxglove::messages::line_primitive::Type::LineStrip as i32,
                    pose: at(&nalgebra::Vector3::zeros(), IDENTITY),
                    thickness: 0.03,
                    scale_invariant: false,
                    points,
                    color: Some(grey),
                    colors: Vec::new(),
                    indices: Vec::new(),
                }],
                triangles: Vec::new(),
                texts: Vec::new(),
                models: Vec::new(),
            }],
        };
        self.tf_buf.clear();
        self.scene_buf.clear();
        tf.encode(&mut self.tf_buf).ok()?;
        scene.encode(&mut self.scene_buf).ok()?;
        Some(SceneMessages { tf: &self.tf_buf, scene: &self.scene_buf })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::Decode;
    use std::path::Path;

    fn two_link() -> Config {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/two-link.toml");
        let mut cfg = Config::from_file(Path::new(path)).unwrap();
        cfg.arm.as_mut().unwrap().tip_link = "tip".into();
        cfg
    }

    #[test]
    fn the_two_link_frames_are_where_the_textbook_puts_them_under_the_root_and_the_arrow_along_the_force() {
        let mut scene = ArmScene::new(&two_link()).unwrap().unwrap();
        assert_eq!((scene.root(), scene.every()), ("base", 20), "50 Hz of a 1 kHz plant");
        let (q1, q2) = (0.3, -0.5);
        let mut t = PlantTruth {
            seq: 40,
            joint_count: 2,
            contact_force_x_n: 3.0,
            contact_force_z_n: 4.0,
            ..Default::default()
        };
        (t.q_rad[0], t.q_rad[1]) = (q1, q2);
        scene.on_state(&ControllerState { tip_ref_x_m: 0.7, tip_ref_z_m: 0.1, ..Default::default() });
        assert!(scene.on_truth(&PlantTruth { seq: 41, ..t }, 0).is_none(), "not a drawn sample");
        let m = scene.on_truth(&t, 1_765_000_000_020_000_000).unwrap();
        let (tf, geometry) = (FrameTransforms::decode(m.tf).unwrap(), SceneUpdate::decode(m.scene).unwrap());
        let frame = |name: &str| tf.transforms.iter().find(|f| f.child_frame_id == name).unwrap().clone();
        assert!(tf.transforms.iter().all(|f| f.parent_frame_id == "base"), "{tf:?}");
        // The arm in the base's x-z plane (config/urdf/two-link.urdf): link 2's frame at the end of
        // link 1, the tip at the end of link 2.
        let at = |f: &FrameTransform| f.translation.as_ref().map(|v| [v.x, v.y, v.z]).unwrap();
        let close = |a: [f64; 3], b: [f64; 3]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12);
        assert!(close(at(&frame("link1")), [0.0; 3]));
        assert!(close(at(&frame("link2")), [0.5 * q1.cos(), 0.0, 0.5 * q1.sin()]));
        let tip = [0.5 * q1.cos() + 0.5 * (q1 + q2).cos(), 0.0, 0.5 * q1.sin() + 0.5 * (q1 + q2).sin()];
        assert!(close(at(&frame("tip")), tip), "{:?}", at(&frame("tip")));
        assert!(close(at(&frame(TIP_REFERENCE_FRAME)), [0.7, 0.0, 0.1]));
        // The arrow starts at the tip and its +x points along F = (3, 0, 4) N, 5 N long at 1 cm/N.
        let e = &geometry.entities[0];
        let arrow = &e.arrows[0];
        let pose = arrow.pose.as_ref().unwrap();
        let o = pose.orientation.unwrap();
        let rot = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(o.w, o.x, o.y, o.z));
        let dir = rot * nalgebra::Vector3::x();
        assert!((dir - nalgebra::Vector3::new(0.6, 0.0, 0.8)).norm() < 1e-12, "{dir}");
        assert!((arrow.shaft_length + arrow.head_length - 5.0 * ARROW_M_PER_N).abs() < 1e-12);
        let p = pose.position.unwrap();
        assert!(close([p.x, p.y, p.z], tip));
        assert_eq!(e.lines[0].points.len(), 4, "base, joint 1, joint 2, the tip");
        assert!(e.cubes.is_empty(), "no plane configured");
    }

    #[test]
    fn the_paper_joint_has_no_scene_and_the_schemas_are_the_sdks() {
        assert!(ArmScene::new(&Config::default()).unwrap().is_none());
        let (tf, scene, encoding) = schemas();
        assert_eq!((tf.name.as_str(), scene.name.as_str()), ("foxglove.FrameTransforms", "foxglove.SceneUpdate"));
        assert_eq!((tf.encoding.as_str(), encoding.as_str()), ("protobuf", "protobuf"));
    }
}
