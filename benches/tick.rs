//! One `BlendedPolicy::step` (weights filtered, every DMP stepped, blended) for the
//! database sizes of the paper's tasks and a large one:
//! synthetic (M=18, F=1, 16 basis), pouring-sized (M=12, F=7, 74 basis),
//! and M=1000, F=7, 30 basis; plus M ∈ {100, 250, 500} at F=7, 30 basis to show the
//! cost is linear in M; and one gliding step per weight filter. Run: `cargo bench --bench tick`.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use reblend_maths::blend::{BlendParams, BlendedPolicy, WeightFilter};
use reblend_maths::db::TrajectoryDb;
use reblend_maths::metric::Metric;
use reblend_sim::tasks::{generated, obstacle};
use std::hint::black_box;

fn bench_db(c: &mut Criterion, group: &str, label: &str, db: &TrajectoryDb, q: &[f64]) {
    let n = db.state_dim();
    let mut p = BlendedPolicy::new(db, &Metric::identity(n), BlendParams::default()).unwrap();
    p.restart(q).unwrap();
    let mut out = p.output();
    let mut g = c.benchmark_group(group);
    g.bench_function(BenchmarkId::from_parameter(label), |b| {
        b.iter(|| {
            // Restart before the phase runs far past the end, so every sample is a
            // mid-movement step (the forcing term is what costs).
            if p.phase() > 1.0 {
                p.restart(q).unwrap();
            }
            p.step(black_box(1e-3), &mut out).unwrap();
            black_box(&out);
        })
    });
    g.finish();
}

fn step(c: &mut Criterion) {
    let synthetic = obstacle::database(obstacle::BASIS).unwrap();
    bench_db(c, "step", "M18_F1_B16", &synthetic, &[1.4, 5.1]);
    let pouring = generated::database(12, 7, 74, 2, 1).unwrap();
    bench_db(c, "step", "M12_F7_B74", &pouring, &[0.5, 0.5]);
    for m in [100, 250, 500, 1000] {
        let db = generated::database(m, 7, 30, 2, 2).unwrap();
        bench_db(c, "step_scaling", &format!("M{m}_F7_B30"), &db, &[0.5, 0.5]);
    }
}

/// One step while the weights glide (the target alternates every 100 steps), for each
/// weight filter: what the second-order filter costs against eq. 12's first-order one.
fn filters(c: &mut Criterion) {
    let pouring = generated::database(12, 7, 74, 2, 1).unwrap();
    let mut g = c.benchmark_group("step_gliding_M12_F7_B74");
    for (name, filter) in
        [("first_eq12", WeightFilter::First), ("second", WeightFilter::Second), ("none", WeightFilter::None)]
    {
        let params = BlendParams { filter, ..BlendParams::default() };
        let mut p = BlendedPolicy::new(&pouring, &Metric::identity(2), params).unwrap();
        p.restart(&[0.3, 0.6]).unwrap();
        let mut out = p.output();
        let mut k = 0u32;
        g.bench_function(BenchmarkId::from_parameter(name), |b| {
            b.iter(|| {
                k = k.wrapping_add(1);
                if k.is_multiple_of(100) {
                    let q = if (k / 100).is_multiple_of(2) { [0.3, 0.6] } else { [0.7, 0.4] };
                    p.set_target(&q).unwrap();
                }
                if p.phase() > 1.0 {
                    p.restart(&[0.3, 0.6]).unwrap();
                }
                p.step(black_box(1e-3), &mut out).unwrap();
                black_box(&out);
            })
        });
    }
    g.finish();
}

fn retarget(c: &mut Criterion) {
    let pouring = generated::database(12, 7, 74, 2, 1).unwrap();
    let mut p = BlendedPolicy::new(&pouring, &Metric::identity(2), BlendParams::default()).unwrap();
    let mut k = 0u32;
    c.bench_function("set_target/M12", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            p.set_target(black_box(&[0.3 + 1e-4 * (k % 1000) as f64, 0.6])).unwrap();
        })
    });
}

criterion_group!(benches, step, filters, retarget);
criterion_main!(benches);
