//! One pose with aperture and force, as the firmware evaluates every control tick.
//! Compared side by side with the budget: 1 us, and 1 ms (the 1 kHz control period).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use myohand_kinematics::{CableHand, FourBar, GripMode, Mechanism};

fn poses(c: &mut Criterion) {
    let fb = FourBar::paper();
    let (lo, hi) = fb.finger_range();
    let mid = 0.5 * (lo + hi);
    c.bench_function("fourbar state + force", |b| {
        b.iter(|| fb.state(black_box(mid)).map(|s| s.grip_force_n(black_box(6.0))))
    });
    for mode in [GripMode::Opposed, GripMode::Lateral] {
        let h = CableHand::paper(mode);
        let (lo, hi) = h.finger_range();
        let mid = 0.5 * (lo + hi);
        c.bench_function(&format!("cable {mode:?} state + force"), |b| {
            b.iter(|| h.state(black_box(mid)).map(|s| s.grip_force_n(black_box(6.0))))
        });
    }
}

criterion_group!(benches, poses);
criterion_main!(benches);
