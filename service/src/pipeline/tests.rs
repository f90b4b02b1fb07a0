//! Unit tests of the pipeline: the size of its outputs, the INS model's roll in its
//! estimates, and batched neural prediction against one vehicle at a time.

use shoal_protocol::{Point, Quaternion, Vector3};

use super::*;

/// Message `k` of a vehicle at rest at 20 m depth, rolled `roll_rad` to starboard, stamped
/// `t_ns`: a position fix every `fix_every` messages, else DVL, heading and IMU in turn.
pub(crate) fn at_rest_message(k: u64, t_ns: u64, fix_every: u64, roll_rad: f64) -> Telemetry {
    use shoal_protocol::{Dvl, Heading, Imu, PositionFix};
    let g = 9.81;
    let v3 = |x, y, z| Vector3 { x, y, z };
    let header = MsgHeader::new(t_ns, k as u32);
    match k % 5 {
        _ if k.is_multiple_of(fix_every) => Telemetry::Fix(PositionFix {
            header,
            source: 0,
            position_ned_m: Point {
                x: 0.0,
                y: 0.0,
                z: 20.0,
            },
            covariance_ned_m2: [0.5, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.5],
        }),
        1 => Telemetry::Dvl(Dvl {
            header,
            velocity_body_mps: v3(0.0, 0.0, 0.0),
            bottom_lock: true,
            velocity_sigma_mps: 0.015,
        }),
        2 => Telemetry::Heading(Heading {
            header,
            yaw_rad: 0.0,
            yaw_sigma_rad: 0.02,
        }),
        // The accelerometer reads -R^T g.
        _ => Telemetry::Imu(Imu {
            header,
            specific_force_body_mps2: v3(0.0, -g * roll_rad.sin(), -g * roll_rad.cos()),
            angular_rate_body_radps: v3(0.0, 0.0, 0.0),
            has_orientation: false,
            ned_from_body: Quaternion::default(),
        }),
    }
}

/// Every output goes through the worker's output buffer by value: the estimate (792
/// bytes) is boxed, so that an innovation (the most frequent output, 96 bytes) is not
/// copied at an estimate's size.
#[test]
fn outputs_are_not_copied_at_an_estimates_size() {
    let output = std::mem::size_of::<PipelineOutput>();
    let largest_unboxed =
        std::mem::size_of::<Innovation>().max(std::mem::size_of::<Coefficients>());
    assert!(
        output <= largest_unboxed + 8,
        "PipelineOutput is {output} bytes"
    );
    assert!(4 * output < std::mem::size_of::<Estimate>());
}

/// A batched neural prediction ahead of `handle` changes nothing: two fleets of five
/// vehicles (kinematic and a two-member neural ensemble) get the same messages in the
/// same order, one with `predict_neural_batch` over each batch's first message per
/// vehicle; their outputs and estimates are the same, bit for bit.
#[test]
fn the_ins_estimate_reports_its_roll() {
    let config = PipelineConfig {
        models: vec![ModelKind::Kinematic, ModelKind::KinematicIns],
        ..PipelineConfig::default()
    };
    let desc = Arc::new(VehicleDescription::builtin_or_file("rexrov").unwrap());
    let mut pipeline = VehiclePipeline::new(Id::new("auv1").unwrap(), desc, &config).unwrap();
    let roll = 0.05;
    let mut out = Vec::new();
    for k in 0..3000_u64 {
        let t = 1_000_000_000 + k * 20_000_000; // 60 s at 50 Hz
        let msg = at_rest_message(k, t, 500, roll);
        pipeline.handle(&msg, &mut out);
    }
    let estimates = pipeline.current_estimates();
    let by_model = |m: &str| estimates.iter().find(|e| e.model == m).unwrap();
    let roll_of = |e: &Estimate| {
        let q = &e.odometry.pose.pose.orientation;
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z))
            .euler_angles()
            .0
    };
    let ins = by_model("kinematic-ins");
    let ins_roll_var = ins.odometry.pose.covariance.0[3 * 6 + 3];
    assert!(
        (roll_of(ins) - roll).abs() < 3.0 * ins_roll_var.sqrt() + 1e-3,
        "INS roll {} +- {}",
        roll_of(ins),
        ins_roll_var.sqrt()
    );
    // At rest roll trades against the sway accelerometer bias (g sin(roll) + b_y), so
    // it is only partly resolved: the tilt splits by the priors (2 deg against the
    // 0.196 m/s^2 turn-on bias: about 3/4 to roll; measured 0.036 +- 0.019 rad).
    assert!(roll_of(ins) > 0.5 * roll, "INS roll {}", roll_of(ins));
    assert!(ins_roll_var > 0.0 && ins_roll_var < 0.035f64.powi(2));
    // The level model reports no roll, and marks it not estimated.
    let level = by_model("kinematic");
    assert_eq!(roll_of(level), 0.0);
    assert_eq!(level.odometry.pose.covariance.0[3 * 6 + 3], -1.0);
}

#[test]
fn neural_batches_change_nothing() {
    use shoal_neural::{Network, NetworkSpec, NeuralConfig, Normalisation};
    use shoal_protocol::{Depth, Dvl, Heading, Imu, PositionFix, ThrusterState};
    let mut norm = Normalisation::identity(8);
    norm.input_std[4..].iter_mut().for_each(|s| *s = 500.0);
    let members = (1..=2)
        .map(|seed| Network::new(NetworkSpec::default(), norm.clone(), seed).unwrap())
        .collect();
    let config = PipelineConfig {
        models: vec![ModelKind::Kinematic, ModelKind::Neural],
        neural: Some(NeuralModel::ensemble(members, &NeuralConfig::default()).unwrap()),
        ..PipelineConfig::default()
    };
    let desc = Arc::new(VehicleDescription::builtin_or_file("rexrov").unwrap());
    let thrusters = desc.thrusters.len();
    const VEHICLES: usize = 5;
    let fleet = || -> Vec<VehiclePipeline> {
        (0..VEHICLES)
            .map(|i| {
                let id = Id::new(format!("auv{i}")).unwrap();
                VehiclePipeline::new(id, desc.clone(), &config).unwrap()
            })
            .collect()
    };
    let (mut plain, mut batched) = (fleet(), fleet());
    let mut buffers = NeuralBatch::default();
    let v3 = |x, y, z| Vector3 { x, y, z };
    let message = |i: usize, k: u64| -> Telemetry {
        // Vehicle i's k-th message, in pairs of equal stamps 40 ms apart (as a sim tick
        // emits several), offset per vehicle.
        let t = 1_000_000_000 + k / 2 * 40_000_000 + i as u64 * 3_000_000;
        let header = MsgHeader::new(t, k as u32);
        let phase = (k as f64 * 0.05 + i as f64).sin();
        match (k + i as u64) % 8 {
            _ if k.is_multiple_of(250) => Telemetry::Fix(PositionFix {
                header,
                source: 0,
                position_ned_m: Point {
                    x: 0.1 * k as f64,
                    y: i as f64,
                    z: 20.0,
                },
                covariance_ned_m2: [0.5, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.5],
            }),
            0 | 3 => Telemetry::Thrusters(ThrusterState {
                header,
                rotor_command: vec![300.0 * phase; thrusters],
                thrust_n: vec![],
            }),
            1 => Telemetry::Dvl(Dvl {
                header,
                velocity_body_mps: v3(0.5 + 0.1 * phase, 0.05, 0.0),
                // Now and then without bottom lock: ignored by the filters.
                bottom_lock: !k.is_multiple_of(5),
                velocity_sigma_mps: 0.02,
            }),
            // Samples the neural filter does not read.
            5 | 6 => Telemetry::Imu(Imu {
                header,
                specific_force_body_mps2: v3(0.01 * phase, 0.0, -9.81),
                angular_rate_body_radps: v3(0.0, 0.0, 0.01 * phase),
                has_orientation: false,
                ned_from_body: Quaternion::default(),
            }),
            2 => Telemetry::Depth(Depth {
                header,
                pressure_pa: 0.0,
                depth_m: 20.0,
                depth_sigma_m: 0.05,
            }),
            _ => Telemetry::Heading(Heading {
                header,
                yaw_rad: 0.1 * phase,
                yaw_sigma_rad: 0.02,
            }),
        }
    };
    let mut next = [0_u64; VEHICLES];
    let (mut advanced, mut looked_past) = (0, 0);
    for round in 0..400_usize {
        // One message per vehicle, vehicle 1 three in some rounds and vehicle 4 only
        // every other round. Some rounds start a vehicle's run with messages its neural
        // filter ignores (IMU, DVL without lock): the pick looks past them.
        let mut batch = Vec::new();
        for (i, k) in next.iter_mut().enumerate() {
            let repeat = if i == 1 && round % 3 == 0 { 3 } else { 1 };
            if i == 4 && round % 2 == 1 {
                continue;
            }
            for _ in 0..repeat {
                batch.push((i, message(i, *k)));
                *k += 1;
            }
        }
        // As the workers pick them.
        let picked =
            neural_batch_candidates(batch.iter().map(|(i, m)| (*i, Some(m))), |i, _, m| {
                Some(batched[*i].neural_step(m))
            });
        looked_past += picked
            .iter()
            .filter(|(v, at)| batch.iter().position(|(i, _)| i == v) != Some(*at))
            .count();
        let mut pairs: Vec<(&mut VehiclePipeline, &Telemetry)> = batched
            .iter_mut()
            .enumerate()
            .filter_map(|(i, p)| {
                let at = picked.iter().find(|(j, _)| *j == i)?.1;
                Some((p, &batch[at].1))
            })
            .collect();
        advanced += predict_neural_batch(&mut pairs, &mut buffers);
        for (i, m) in &batch {
            let (mut a, mut b) = (Vec::new(), Vec::new());
            plain[*i].handle(m, &mut a);
            batched[*i].handle(m, &mut b);
            assert_eq!(format!("{a:?}"), format!("{b:?}"), "round {round}");
        }
    }
    for (a, b) in plain.iter().zip(&batched) {
        assert_eq!(a.current_estimates(), b.current_estimates());
        assert_eq!(a.counters(), b.counters());
    }
    // The batches did the neural predictions: close to one per vehicle per round.
    assert!(advanced > 500, "{advanced} filters advanced in batches");
    assert!(
        looked_past > 20,
        "{looked_past} picks past an ignored message"
    );
    let accepted: Vec<u64> = batched.iter().map(|p| p.counters().accepted).collect();
    assert!(accepted.iter().all(|&a| a > 150), "{accepted:?}");
}
