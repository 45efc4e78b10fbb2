//! Foxglove layouts, made for a run's joints from its config ([`layout`]): one series per joint in
//! each plot, labelled with the joint's name, so the paper's joint shows its one line per
//! quantity, a 2-link arm two and the Panda seven (never the unused slots of the samples' fixed
//! capacity).
//!
//! Why generated: the panels are the same for every joint count, only N and the names differ; a
//! file per config written by hand would drift from the samples. `flexjoint layout` writes it; the
//! presets' layouts in `foxglove/` are this function's output (a test keeps them equal), and a
//! test checks every path against the fields of a recorded run.
//!
//! One rule of presentation depends on N: the torque panel overlays desired and measured torque
//! for one joint (the paper's Figs. 5-8), and shows each joint's error e = tau_d - tau for an arm
//! (2N overlaid lines of gravity-sized torques would hide errors of a few mNm).

use serde_json::{Value, json};

/// Line colours, one per joint (Tableau 10).
const COLORS: [&str; 10] =
    ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"];

fn path(value: String, label: String, color: &str) -> Value {
    json!({ "value": value, "enabled": true, "timestampMethod": "headerStamp", "label": label, "color": color })
}

fn plot(title: &str, paths: Vec<Value>) -> Value {
    json!({
        "title": title,
        "showLegend": true,
        "legendDisplay": "floating",
        "isSynced": true,
        "xAxisVal": "timestamp",
        "followingViewWidth": 5,
        "paths": paths,
    })
}

/// For every joint, one series per (topic.field, what) of `series`: `topic.field[i]`, labelled
/// `what` for one joint and `i name what` for an arm.
fn per_joint(joints: &[String], series: &[(&str, &str)]) -> Vec<Value> {
    let one = joints.len() == 1;
    let mut paths = Vec::new();
    for (i, name) in joints.iter().enumerate() {
        for (s, (field, what)) in series.iter().enumerate() {
            let label = if one { (*what).to_owned() } else { format!("{} {name} {what}", i + 1) };
            let color = if one { COLORS[s % COLORS.len()] } else { COLORS[(i + 3 * s) % COLORS.len()] };
            paths.push(path(format!("{field}[{i}]"), label, color));
        }
    }
    paths
}

/// The layout of a run whose joints are `joint_names` (the paper's joint: `["joint"]`; an arm: the
/// URDF's names, chain order): the torques, each DOB's estimate against the disturbance it
/// estimates (the plant's truth), the motor torque commanded and applied, the link angles, an
/// arm's coupling torques, the loop timing, `/log`, the timing summary and the Parameters panel
/// (live tuning).
///
/// An arm (`root_frame`: its URDF's root link) also gets the 3D panel of its frames and geometry
/// (`/tf`, `/arm/scene`: [`crate::scene`]) and a plot of its tip against the tip reference and the
/// contact force.
pub fn layout(joint_names: &[String], root_frame: Option<&str>) -> Value {
    let j = joint_names;
    let one = j.len() == 1;
    let torque = if one {
        plot(
            "Joint torque: desired vs measured [Nm]",
            per_joint(
                j,
                &[
                    ("/controller/state.tau_d_nm", "tau_d (desired)"),
                    ("/controller/state.tau_nm", "tau (torque sensor)"),
                ],
            ),
        )
    } else {
        plot("Torque error e = tau_d - tau per joint [Nm]", per_joint(j, &[("/controller/state.e_nm", "e")]))
    };
    let timing = plot(
        "Loop timing [ns]",
        vec![
            path("/controller/state.wake_latency_ns".into(), "wake-up latency".into(), "#e377c2"),
            path("/controller/state.exec_ns".into(), "execution time".into(), "#7f7f7f"),
            path("/plant/truth.loop_delay_ns".into(), "loop delay (plant)".into(), "#9467bd"),
        ],
    );
    let mut panels = serde_json::Map::new();
    panels.insert("Plot!torque".into(), torque);
    panels.insert(
        "Plot!disturbance".into(),
        plot(
            "Disturbance: DOB estimate vs what it estimates (truth) [Nm]",
            per_joint(
                j,
                &[("/controller/state.d_hat_nm", "d_hat (DOB)"), ("/plant/truth.disturbance_equiv_nm", "d (true)")],
            ),
        ),
    );
    panels.insert(
        "Plot!motor".into(),
        plot(
            "Motor torque [Nm]",
            per_joint(
                j,
                &[
                    ("/controller/state.tau_m_nm", "tau_m commanded"),
                    ("/plant/truth.tau_m_applied_nm", "tau_m applied"),
                ],
            ),
        ),
    );
    panels.insert(
        "Plot!link".into(),
        plot(
            "Link angle [rad]",
            per_joint(j, &[("/plant/truth.q_rad", "q (link)"), ("/joint/sensor.link_angle_rad", "q (encoder)")]),
        ),
    );
    panels.insert("Plot!timing".into(), timing);
    panels.insert("Log!log".into(), json!({ "topicToRender": "/log", "minLogLevel": 1 }));
    panels.insert(
        "RawMessages!timing".into(),
        json!({ "topicPath": "/controller/timing", "diffEnabled": false, "expansion": "all" }),
    );
    panels.insert("Parameters!tuning".into(), json!({ "title": "Parameters (live connection: edit to tune)" }));
    let plots = if one {
        json!({
            "direction": "row",
            "splitPercentage": 50,
            "first": { "direction": "column", "first": "Plot!torque", "second": "Plot!disturbance", "splitPercentage": 50 },
            "second": { "direction": "column", "first": "Plot!motor", "second": "Plot!link", "splitPercentage": 50 },
        })
    } else {
        panels.insert(
            "Plot!coupling".into(),
            plot(
                "Coupling torque from the other links (truth) [Nm]",
                per_joint(j, &[("/plant/truth.coupling_nm", "coupling")]),
            ),
        );
        match root_frame {
            None => json!({
                "direction": "row",
                "splitPercentage": 33,
                "first": { "direction": "column", "first": "Plot!torque", "second": "Plot!coupling", "splitPercentage": 50 },
                "second": {
                    "direction": "row",
                    "splitPercentage": 50,
                    "first": { "direction": "column", "first": "Plot!disturbance", "second": "Plot!motor", "splitPercentage": 50 },
                    "second": "Plot!link",
                },
            }),
            Some(root) => {
                panels.insert("3D!arm".into(), arm_3d(root));
                panels.insert(
                    "Plot!tip".into(),
                    plot(
                        "Tip (truth) vs its reference (controller) [m]",
                        vec![
                            path("/plant/truth.tip_x_m".into(), "x".into(), "#1f77b4"),
                            path("/controller/state.tip_ref_x_m".into(), "x_ref".into(), "#aec7e8"),
                            path("/plant/truth.tip_y_m".into(), "y".into(), "#2ca02c"),
                            path("/controller/state.tip_ref_y_m".into(), "y_ref".into(), "#98df8a"),
                            path("/plant/truth.tip_z_m".into(), "z".into(), "#d62728"),
                            path("/controller/state.tip_ref_z_m".into(), "z_ref".into(), "#ff9896"),
                        ],
                    ),
                );
                panels.insert(
                    "Plot!contact".into(),
                    plot(
                        "Contact force on the tip (truth) [N]",
                        vec![
                            path("/plant/truth.contact_force_x_n".into(), "F_x".into(), "#1f77b4"),
                            path("/plant/truth.contact_force_y_n".into(), "F_y".into(), "#2ca02c"),
                            path("/plant/truth.contact_force_z_n".into(), "F_z".into(), "#d62728"),
                        ],
                    ),
                );
                json!({
                    "direction": "row",
                    "splitPercentage": 33,
                    "first": {
                        "direction": "column",
                        "first": "Plot!torque",
                        "second": { "direction": "column", "first": "Plot!coupling", "second": "Plot!link", "splitPercentage": 50 },
                        "splitPercentage": 34,
                    },
                    "second": {
                        "direction": "row",
                        "splitPercentage": 50,
                        "first": { "direction": "column", "first": "Plot!disturbance", "second": "Plot!motor", "splitPercentage": 50 },
                        "second": {
                            "direction": "column",
                            "first": "3D!arm",
                            "second": { "direction": "row", "first": "Plot!tip", "second": "Plot!contact", "splitPercentage": 60 },
                            "splitPercentage": 60,
                        },
                    },
                })
            }
        }
    };
    json!({
        "configById": panels,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": { "speed": 1 },
        "layout": {
            "direction": "column",
            "splitPercentage": 66,
            "first": plots,
            "second": {
                "direction": "row",
                "splitPercentage": 50,
                "first": "Plot!timing",
                "second": {
                    "direction": "row",
                    "first": "Log!log",
                    "second": { "direction": "column", "first": "RawMessages!timing", "second": "Parameters!tuning", "splitPercentage": 55 },
                    "splitPercentage": 60,
                },
            },
        },
    })
}

/// Foxglove's 3D panel on an arm's root frame: the link frames (`/tf`) and the geometry
/// (`/arm/scene`), a grid on the root's floor, looking at the arm from the front right.
fn arm_3d(root: &str) -> Value {
    json!({
        "followTf": root,
        "followMode": "follow-none",
        "scene": { "enableStats": false },
        "transforms": { "labelSize": 0.02, "axisScale": 0.5 },
        "topics": { crate::scene::SCENE_CHANNEL: { "visible": true } },
        "layers": {
            "grid": { "layerId": "foxglove.Grid", "visible": true, "frameId": root, "size": 2, "divisions": 20 }
        },
        "cameraState": {
            "distance": 2.2,
            "perspective": true,
            "phi": 60,
            "thetaOffset": 45,
            "targetOffset": [0.0, 0.0, 0.4],
            "target": [0, 0, 0],
            "targetOrientation": [0, 0, 0, 1],
            "fovy": 45,
            "near": 0.01,
            "far": 100
        }
    })
}

/// The layout of a replay's what-if record (`flexjoint replay --set`): the run's [`layout`] with the
/// replayed commands beside the recorded ones in the motor-torque plot, in a colour of their own.
pub fn with_replay(joint_names: &[String]) -> Value {
    let mut l = layout(joint_names, None);
    let mut replayed = per_joint(joint_names, &[("/replay/controller/state.tau_m_nm", "tau_m replayed (what-if)")]);
    for p in &mut replayed {
        p["color"] = json!("#d62728");
        p["lineSize"] = json!(1);
    }
    if let Some(paths) = l["configById"]["Plot!motor"]["paths"].as_array_mut() {
        paths.extend(replayed);
    }
    l["configById"]["Plot!motor"]["title"] = json!("Motor torque: recorded vs replayed (open loop) [Nm]");
    l
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_layout_has_its_series_per_joint_and_every_panel_placed() {
        let names: Vec<String> = ["shoulder", "elbow"].map(String::from).to_vec();
        let l = layout(&names, None);
        let err = &l["configById"]["Plot!torque"]["paths"];
        assert_eq!(err.as_array().unwrap().len(), 2);
        assert_eq!(err[1]["value"], "/controller/state.e_nm[1]");
        assert_eq!(err[1]["label"], "2 elbow e");
        let one = layout(&["joint".to_owned()], None);
        let torque = &one["configById"]["Plot!torque"]["paths"];
        assert_eq!(
            (torque[0]["value"].as_str(), torque[1]["value"].as_str()),
            (Some("/controller/state.tau_d_nm[0]"), Some("/controller/state.tau_nm[0]"))
        );
        assert_eq!(torque[0]["label"], "tau_d (desired)");
        let replay = with_replay(&names);
        let motor = replay["configById"]["Plot!motor"]["paths"].as_array().unwrap();
        assert_eq!(motor.len(), 6, "the recorded pair per joint, then one replayed series per joint");
        assert_eq!(motor[5]["value"], "/replay/controller/state.tau_m_nm[1]");
        for l in [l, one, replay] {
            let tree = l["layout"].to_string();
            for id in l["configById"].as_object().unwrap().keys() {
                assert!(tree.contains(&format!("\"{id}\"")), "{id} is not placed in the layout tree");
            }
        }
    }
}
