//! `flexjoint analyze`: margins of every joint's sampled-data torque loop (see
//! `flexjoint_sim::analysis`): the paper's joint hanging at q = 0, an arm's joints at the nominal
//! pose in full and at the other poses the stability rule checks (a move's path) by their delay
//! margins.

use super::common_args::ScenarioArgs;
use anyhow::Result;
use clap::Args;
use flexjoint_common::config::{Config, ControlMode};
use flexjoint_sim::analysis::{
    ArmJointLoop, LinkInertia, LoopAnalysis, RulePose, analyze_joint, arm_joint_loops_at, joint_delay_margin_s,
    joint_loops, rule_poses,
};
use std::process::ExitCode;

/// Arguments of `flexjoint analyze`.
#[derive(Debug, Args)]
#[command(
    after_help = "For an [arm] config every joint is analysed as the paper's one-joint loop at the nominal pose \
(scenario.initial_link_angles_rad): gravity's slope dg_i/dq_i in the link and, through the gravity compensation, in \
the reference, with an impedance scenario's joint-space stiffness and damping there too; the link inertia both M_ii (the \
other joints held) and the articulated 1/(M^-1)_ii (the others free), and what is shown is the worse of the two \
(`inertia`); the rest of the coupling is left to each joint's DOB (docs/ARM.md §10).\n\n\
A move (joint-move, cartesian-move) is also analysed where it takes the arm: at the impedance's equilibrium with its \
references at 25, 50, 75 and 100 % of the path (into a [plant.contact] plane: the equilibrium against the plane, its \
force on the tip, the law's force in its stiffness). `along the scenario` prints each pose and, per mode, the smallest \
delay margin and its joint (`--json`: `poses`, every joint). The stability rule and the verdict's delay margin take \
every pose."
)]
pub struct AnalyzeArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".to_owned(), |x| format!("{x:.digits$}"))
}

fn json(inertia: LinkInertia, a: &LoopAnalysis, period_s: f64) -> serde_json::Value {
    serde_json::json!({
        "mode": a.mode.as_str(),
        "link_inertia_model": inertia.as_str(),
        "stable": a.stable,
        "torque_loop_radius": a.torque_loop_radius,
        "pendulum_radius": a.pendulum_radius,
        "pendulum_growth_per_10s": a.pendulum_radius.map(|r| r.powf(10.0 / period_s)),
        "gain_margin_db": a.gain_margin_db,
        "phase_margin_deg": a.phase_margin_deg,
        "crossover_hz": a.crossover_hz,
        "delay_margin_us": a.delay_margin_s.map(|d| d * 1e6),
        "poles": a.poles.iter().map(|p| [p.re, p.im]).collect::<Vec<_>>(),
    })
}

/// The modes to analyse: the one given with `--mode`, else pd and pd+dob (pd+dob+ff has the loop
/// of pd+dob for a fixed reference; an arm's gravity compensation feeds it forward too, so an
/// arm configured with pd+dob+ff gets that mode as well).
fn modes(a: &AnalyzeArgs, cfg: &Config, loops: &[ArmJointLoop]) -> Vec<ControlMode> {
    match a.scenario.mode {
        Some(_) => vec![cfg.controller.mode],
        None if loops.iter().any(|l| l.compensated) && cfg.controller.mode == ControlMode::PdDobFf => {
            vec![ControlMode::Pd, ControlMode::PdDob, ControlMode::PdDobFf]
        }
        None => vec![ControlMode::Pd, ControlMode::PdDob],
    }
}

/// What a growing link pair means: the one-joint pendulum lacks damping (docs/PHYSICS.md §7);
/// an arm joint's gravity compensation leaves a negative spring (docs/ARM.md §10).
const PENDULUM_GROWS: &str = "grows: add link damping, see docs/PHYSICS.md §7";
const ARM_LINK_GROWS: &str = "grows: the gravity compensation leaves part of a falling slope dg/dq < 0 in the loop; pd+dob+ff leaves the least, see docs/ARM.md §10";

fn print_analysis(l: &ArmJointLoop, inertia: LinkInertia, x: &LoopAnalysis, t: f64, indent: &str, grows: &str) {
    match inertia {
        LinkInertia::Held if l.coupled() => {
            outln!("{indent}== {} (worse with the other joints held: M_ii)", x.mode)
        }
        LinkInertia::Held => outln!("{indent}== {}", x.mode),
        LinkInertia::Articulated => outln!(
            "{indent}== {} (worse with the other joints free: articulated inertia {:.6} kg m^2)",
            x.mode,
            l.articulated_inertia_kgm2
        ),
    }
    outln!(
        "{indent}  torque loop: {} (largest |pole| {:.6})",
        if x.stable { "stable" } else { "UNSTABLE" },
        x.torque_loop_radius
    );
    if let Some(r) = x.pendulum_radius {
        let g = r.powf(10.0 / t);
        outln!(
            "{indent}  link-pendulum pair: |pole| {r:.8} -> x{g:.3} per 10 s ({})",
            if r < 1.0 { "decays" } else { grows }
        );
    }
    outln!(
        "{indent}  gain margin {} dB, phase margin {} deg at {} Hz",
        opt(x.gain_margin_db, 1),
        opt(x.phase_margin_deg, 1),
        opt(x.crossover_hz, 1)
    );
    outln!(
        "{indent}  delay margin: {} us of loop delay (sensor stamp -> command applied) before the torque loop goes unstable",
        opt(x.delay_margin_s.map(|d| d * 1e6), 0)
    );
}

/// A joint's stability without delay and its delay margin [s] (`joint_delay_margin_s`).
type JointMargin = (bool, Option<f64>);

/// Run it: both modes with a DOB difference (pd, pd+dob), or the one given with `--mode`, for
/// every joint.
pub fn run(a: AnalyzeArgs) -> Result<ExitCode> {
    let cfg = a.scenario.load_stack()?;
    // The start's loops in full; an arm's other poses the rule checks (a move's path, contact).
    let (loops, others): (Vec<ArmJointLoop>, Vec<(RulePose, Vec<ArmJointLoop>)>) = match &cfg.arm {
        None => (joint_loops(&cfg)?, Vec::new()),
        Some(_) => {
            let model = flexjoint_sim::setup::load_arm(&cfg)?.0;
            let mut poses = rule_poses(&cfg, &model)?.into_iter();
            let start = poses.next().expect("the start is the first pose");
            let others = poses.map(|p| {
                let l = arm_joint_loops_at(&cfg, &model, &p);
                (p, l)
            });
            (arm_joint_loops_at(&cfg, &model, &start), others.collect())
        }
    };
    let t = cfg.timing.period_s;
    let modes = modes(&a, &cfg, &loops);
    let mut results: Vec<(&ArmJointLoop, Vec<(LinkInertia, LoopAnalysis)>)> = Vec::new();
    for l in &loops {
        let mut per_mode = Vec::new();
        for &m in &modes {
            per_mode.push(analyze_joint(l, m)?);
        }
        results.push((l, per_mode));
    }
    // Per other pose, per mode, each joint's stability and delay margin (the worse inertia) [s].
    let mut along: Vec<(&RulePose, Vec<Vec<JointMargin>>)> = Vec::new();
    for (p, ls) in &others {
        let mut per_mode = Vec::new();
        for &m in &modes {
            per_mode.push(ls.iter().map(|l| Ok(joint_delay_margin_s(l, m)?)).collect::<Result<Vec<_>>>()?);
        }
        along.push((p, per_mode));
    }
    let pose = cfg.nominal_pose_rad();
    if a.json {
        let joints: Vec<_> = results
            .iter()
            .enumerate()
            .map(|(i, (l, per_mode))| {
                serde_json::json!({
                    "joint": i + 1,
                    "name": l.name,
                    "link_inertia_kgm2": l.link_inertia_kgm2(),
                    "articulated_inertia_kgm2": l.articulated_inertia_kgm2,
                    "nominal_link_inertia_kgm2": l.nominal_link_inertia_kgm2(),
                    "impedance_stiffness_nm_per_rad": l.impedance_stiffness_nm_per_rad,
                    "impedance_damping_nms_per_rad": l.impedance_damping_nms_per_rad,
                    "gravity_stiffness_nm_per_rad": l.gravity_stiffness_nm_per_rad,
                    "gravity_compensated": l.compensated,
                    "kp": l.cfg.controller.kp,
                    "kd_s": l.cfg.controller.kd_s,
                    "modes": per_mode.iter().map(|(m, x)| json(*m, x, t)).collect::<Vec<_>>(),
                })
            })
            .collect();
        let poses: Vec<_> = along
            .iter()
            .zip(&others)
            .map(|((p, per_mode), (_, ls))| {
                serde_json::json!({
                    "what": p.what,
                    "q_rad": p.q_rad,
                    "move_fraction": p.move_fraction,
                    "contact_force_n": p.contact_force_n,
                    "joints": ls.iter().enumerate().map(|(i, l)| serde_json::json!({
                        "name": l.name,
                        "impedance_stiffness_nm_per_rad": l.impedance_stiffness_nm_per_rad,
                        "modes": modes.iter().zip(per_mode).map(|(m, d)| serde_json::json!({
                            "mode": m.as_str(),
                            "stable": d[i].0,
                            "delay_margin_us": d[i].1.map(|d| d * 1e6),
                        })).collect::<Vec<_>>(),
                    })).collect::<Vec<_>>(),
                })
            })
            .collect();
        let doc = serde_json::json!({
            "nominal_pose_rad": pose,
            "period_s": t,
            "joints": joints,
            "poses": poses,
        });
        outln!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(ExitCode::SUCCESS);
    }
    outln!(
        "{} joint{}, each the paper's sampled-data loop linearised at the nominal pose q = {pose:?} rad (an arm's: the worse of its other joints held and free, the rest of the coupling left to each DOB), T = {t} s; pd+dob+ff has the loop of pd+dob but for a gravity compensation",
        loops.len(),
        if loops.len() == 1 { "" } else { "s" },
    );
    if !cfg.runs_control_law() {
        outln!("note: scenario free runs no controller; these are the loops of gravity-comp with the configured gains");
    }
    for (i, (l, per_mode)) in results.iter().enumerate() {
        outln!(
            "joint {} ({}): M_ii = {:.6} kg m^2 (articulated {:.6}), Jn = {:.6} kg m^2, dg/dq = {:.4} Nm/rad ({}), Kp = {}, Kd = {} s{}",
            i + 1,
            l.name,
            l.link_inertia_kgm2(),
            l.articulated_inertia_kgm2,
            l.nominal_link_inertia_kgm2(),
            l.gravity_stiffness_nm_per_rad,
            if l.compensated { "compensated" } else { "a fixed reference" },
            l.cfg.controller.kp,
            l.cfg.controller.kd_s,
            if l.impedance_stiffness_nm_per_rad > 0.0 || l.impedance_damping_nms_per_rad > 0.0 {
                format!(
                    ", impedance K = {:.4} Nm/rad, D = {:.4} Nm s/rad",
                    l.impedance_stiffness_nm_per_rad, l.impedance_damping_nms_per_rad
                )
            } else {
                String::new()
            }
        );
        for (inertia, x) in per_mode {
            let grows =
                if l.compensated && l.gravity_stiffness_nm_per_rad < 0.0 { ARM_LINK_GROWS } else { PENDULUM_GROWS };
            print_analysis(l, *inertia, x, t, "  ", grows);
        }
    }
    if !along.is_empty() {
        outln!(
            "along the scenario (the stability rule checks each pose as the start; per mode the smallest delay margin, the worse inertia):"
        );
    }
    for (p, per_mode) in &along {
        let force = p.contact_force_n.map_or(String::new(), |f| {
            format!(", the plane's force {:.2} N", f.iter().map(|x| x * x).sum::<f64>().sqrt())
        });
        let q: Vec<String> = p.q_rad.iter().map(|q| format!("{q:.4}")).collect();
        let margins: Vec<String> = modes
            .iter()
            .zip(per_mode)
            .map(|(m, d)| {
                let smallest =
                    d.iter().enumerate().filter_map(|(i, d)| d.1.map(|d| (i, d))).min_by(|a, b| a.1.total_cmp(&b.1));
                match (d.iter().position(|d| !d.0), smallest) {
                    (Some(i), _) => format!("{m} UNSTABLE ({})", loops[i].name),
                    (None, Some((i, d))) => format!("{m} {:.0} us ({})", d * 1e6, loops[i].name),
                    (None, None) => format!("{m} - (no joint loses stability within 10 periods)"),
                }
            })
            .collect();
        outln!("  {} (q = [{}] rad{force}): {}", p.what, q.join(", "), margins.join(", "));
    }
    Ok(ExitCode::SUCCESS)
}
