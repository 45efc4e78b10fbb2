//! Foxglove layouts: the one-joint stack's (`foxglove/flexjoint.json`, written by hand) and an
//! arm's, made for its N joints from the config ([`arm_layout`]): one series per joint in each
//! plot, labelled with the URDF joint's name, so a 2-link arm shows two lines and the Panda seven
//! (never the unused slots of the arm samples' fixed capacity).
//!
//! Why generated: the panels are the same for every arm, only N and the names differ; a file per
//! arm written by hand would drift from the samples. `flexjoint layout` writes it; the presets'
//! layouts in `foxglove/` are this function's output (a test keeps them equal), and a test
//! checks every path against the fields of a recorded run.

use serde_json::{Value, json};

/// The one-joint stack's layout (`foxglove/flexjoint.json`).
pub const JOINT_LAYOUT: &str = include_str!("../../foxglove/flexjoint.json");

/// Line colours, one per joint (Tableau 10, as the one-joint layout).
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

/// One series per joint of `topic.field[i]`.
fn per_joint(topic: &str, field: &str, joints: &[String]) -> Vec<Value> {
    joints
        .iter()
        .enumerate()
        .map(|(i, name)| path(format!("{topic}.{field}[{i}]"), format!("{} {name}", i + 1), COLORS[i % COLORS.len()]))
        .collect()
}

/// The layout of an arm whose joints are `joint_names` (URDF names, chain order): per-joint plots
/// of the torque error, the measured torque, the DOB estimate, the coupling torque it rejects,
/// the motor command and the link angle; the loop timing; `/log`; the timing summary.
pub fn arm_layout(joint_names: &[String]) -> Value {
    let j = joint_names;
    let timing = plot(
        "Loop timing [ns]",
        vec![
            path("/arm/controller/state.wake_latency_ns".into(), "wake-up latency".into(), "#e377c2"),
            path("/arm/controller/state.exec_ns".into(), "execution time".into(), "#8c564b"),
            path("/arm/plant/truth.loop_delay_ns".into(), "loop delay (plant)".into(), "#7f7f7f"),
        ],
    );
    json!({
        "configById": {
            "Plot!arm_error": plot("Torque error e = tau_d - tau per joint [Nm]", per_joint("/arm/controller/state", "e_nm", j)),
            "Plot!arm_torque": plot("Joint torque (torque sensors) [Nm]", per_joint("/arm/sensor", "tau_nm", j)),
            "Plot!arm_dhat": plot("DOB estimate d_hat per joint [Nm]", per_joint("/arm/controller/state", "d_hat_nm", j)),
            "Plot!arm_coupling": plot("Coupling torque from the other links (truth) [Nm]", per_joint("/arm/plant/truth", "coupling_nm", j)),
            "Plot!arm_command": plot("Motor torque commanded [Nm]", per_joint("/arm/command", "tau_m_nm", j)),
            "Plot!arm_q": plot("Link angle q [rad]", per_joint("/arm/plant/truth", "q_rad", j)),
            "Plot!timing": timing,
            "Log!log": { "topicToRender": "/log", "minLogLevel": 1 },
            "RawMessages!timing": { "topicPath": "/controller/timing", "diffEnabled": false, "expansion": "all" },
        },
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": { "speed": 1 },
        "layout": {
            "direction": "column",
            "splitPercentage": 70,
            "first": {
                "direction": "row",
                "splitPercentage": 33,
                "first": { "direction": "column", "first": "Plot!arm_error", "second": "Plot!arm_torque", "splitPercentage": 50 },
                "second": {
                    "direction": "row",
                    "splitPercentage": 50,
                    "first": { "direction": "column", "first": "Plot!arm_dhat", "second": "Plot!arm_coupling", "splitPercentage": 50 },
                    "second": { "direction": "column", "first": "Plot!arm_command", "second": "Plot!arm_q", "splitPercentage": 50 },
                },
            },
            "second": {
                "direction": "row",
                "splitPercentage": 50,
                "first": "Plot!timing",
                "second": { "direction": "row", "first": "Log!log", "second": "RawMessages!timing", "splitPercentage": 60 },
            },
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_arm_layout_has_one_series_per_joint_and_every_panel_placed() {
        let names: Vec<String> = ["shoulder", "elbow"].map(String::from).to_vec();
        let l = arm_layout(&names);
        let err = &l["configById"]["Plot!arm_error"]["paths"];
        assert_eq!(err.as_array().unwrap().len(), 2);
        assert_eq!(err[1]["value"], "/arm/controller/state.e_nm[1]");
        assert_eq!(err[1]["label"], "2 elbow");
        let tree = l["layout"].to_string();
        for id in l["configById"].as_object().unwrap().keys() {
            assert!(tree.contains(&format!("\"{id}\"")), "{id} is not placed in the layout tree");
        }
        let one: Value = serde_json::from_str(JOINT_LAYOUT).unwrap();
        assert!(one["configById"].get("Plot!torque").is_some());
    }
}
