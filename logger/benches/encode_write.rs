//! The logger's cost per message: CDR-encode one sample and write it to the MCAP file
//! (`McapRecorder::record`), with the run's real settings — zstd, 256 KiB chunks, compression
//! inline in the writing thread — so the chunk compression is amortised into the figure.
//! The file goes to the system temp directory and is deleted afterwards.

use criterion::{Criterion, criterion_group, criterion_main};
use flexjoint_common::clock::EpochMap;
use flexjoint_common::config::Config;
use flexjoint_common::samples::{ControllerState, JointSensorSample, per_joint};
use flexjoint_logger::recorder::{McapRecorder, TimeBase, Topic};
use std::hint::black_box;

fn encode_write(c: &mut Criterion) {
    let cfg = Config::default();
    let path = std::env::temp_dir().join(format!("flexjoint_bench_{}.mcap", std::process::id()));
    let mut rec =
        McapRecorder::create(&path, &cfg.logger, TimeBase::RealTime(EpochMap::now())).expect("temp MCAP file");
    let mut g = c.benchmark_group("logger_record");
    let mut seq = 0u64;
    g.bench_function("controller_state", |b| {
        b.iter(|| {
            seq += 1;
            // Varying fields, so zstd sees data like a run's, not one repeated message.
            let s = ControllerState {
                seq,
                sensor_seq: seq,
                stamp_ns: seq * 1_000_000,
                joint_count: 1,
                tau_d_nm: per_joint(&[2.0]),
                tau_nm: per_joint(&[(seq as f64 * 0.0628).sin() * 4.0]),
                e_nm: per_joint(&[2.0 - (seq as f64 * 0.0628).sin() * 4.0]),
                d_hat_nm: per_joint(&[(seq as f64 * 0.0628).cos() * 50.0]),
                tau_m_nm: per_joint(&[(seq as f64 * 0.0628).cos() * 30.0]),
                wake_latency_ns: 20_000 + seq % 7919,
                exec_ns: 2_000 + seq % 613,
                ..ControllerState::default()
            };
            rec.record(Topic::ControllerState, 1, s.stamp_ns + 50_000, black_box(&s)).unwrap();
        })
    });
    g.bench_function("joint_sensor_sample", |b| {
        b.iter(|| {
            seq += 1;
            let s = JointSensorSample {
                seq,
                stamp_ns: seq * 1_000_000,
                sim_time_s: seq as f64 * 1e-3,
                joint_count: 1,
                tau_nm: per_joint(&[(seq as f64 * 0.0628).sin() * 4.0]),
                ..JointSensorSample::default()
            };
            rec.record(Topic::Sensor, 2, s.stamp_ns + 30_000, black_box(&s)).unwrap();
        })
    });
    g.finish();
    drop(rec);
    let _ = std::fs::remove_file(&path);
}

criterion_group!(benches, encode_write);
criterion_main!(benches);
