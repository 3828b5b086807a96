//! One HIT tracking step (prediction, leaf likelihoods, upward and downward
//! propagation) on the IT tree and on balanced trees of 50, 500 and 5,000
//! leaves. Targets: the IT step under 1 µs; cost linear in the node count.
//!
//! Run: `cargo bench -p tandem-shared --bench step`

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::Point3;
use tandem_shared::BehaviorParams;
use tandem_shared::flow::cell::{ITVT_KAPPA, build_it_tree, default_regions};
use tandem_shared::hit::motion::MotionStep;
use tandem_shared::hit::tracker::TreeTracker;
use tandem_shared::hit::tree::{Goal, IntentionTree, NodeSpec};

/// A tree with `leaves` leaves under groups of at most 10, three levels deep.
fn balanced_tree(leaves: usize) -> IntentionTree {
    let mut next = 0;
    let mut leaf = || {
        next += 1;
        let i = next as f64;
        NodeSpec::leaf(format!("g{next}"), Goal::Fixed(Point3::new(i.sin(), i.cos(), 0.01 * i)))
    };
    let per_group = 10;
    let groups = leaves.div_ceil(per_group);
    let supergroups = groups.div_ceil(per_group);
    let mut remaining = leaves;
    let children = (0..supergroups)
        .map(|s| {
            let gs = (0..per_group.min(groups - s * per_group))
                .map(|g| {
                    let n = per_group.min(remaining);
                    remaining -= n;
                    NodeSpec::group(format!("s{s}g{g}"), (0..n).map(|_| leaf()).collect())
                })
                .filter(|g| !g.children.is_empty())
                .collect();
            NodeSpec::group(format!("s{s}"), gs)
        })
        .collect();
    IntentionTree::from_spec(&NodeSpec::group("root", children)).unwrap()
}

/// A short wrist motion that keeps every likelihood informative.
fn motions() -> Vec<MotionStep> {
    (0..64)
        .map(|k| {
            let s = k as f64 * 0.05;
            MotionStep {
                x_t: Point3::new(0.5 + 0.1 * s.sin(), -0.1 * s.cos(), 0.1),
                x_next: Point3::new(0.5 + 0.1 * (s + 0.05).sin(), -0.1 * (s + 0.05).cos(), 0.1),
                v_t: 0.05 + 0.3 * (k % 4) as f64 / 3.0,
                dt: 1.0 / 30.0,
            }
        })
        .collect()
}

fn bench_step(c: &mut Criterion) {
    let params = BehaviorParams::default();
    let motions = motions();
    let ee = Some(Point3::new(0.3, 0.1, 0.3));
    let mut group = c.benchmark_group("hit_step");
    let mut trees = vec![("it".to_owned(), build_it_tree(&default_regions(), ITVT_KAPPA).unwrap())];
    for leaves in [50, 500, 5_000] {
        trees.push((format!("{leaves}_leaves"), balanced_tree(leaves)));
    }
    for (name, tree) in trees {
        group.throughput(Throughput::Elements(tree.len() as u64));
        let mut tracker = TreeTracker::new(tree.clone(), params);
        let mut k = 0;
        group.bench_function(BenchmarkId::new(name, format!("{}_nodes", tree.len())), |b| {
            b.iter(|| {
                k = (k + 1) % motions.len();
                black_box(tracker.advance(black_box(&motions[k]), ee));
                black_box(tracker.filter().marginals()[1])
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_step);
criterion_main!(benches);
