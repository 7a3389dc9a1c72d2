//! IMFIL on standard functions with known minima: smooth, noisy, rough, and with bounds active at the optimum.

use drlisa::localize::imfil::{ImfilOptions, StopReason, minimize};
use drlisa::sim::rng::Rng;

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt()
}

#[test]
fn weighted_quadratic_in_6d() {
    // The shape of the localization problem: metres and radians with different curvatures, ±1 m / ±3° box.
    let xs = [0.3, -0.2, 0.1, 0.01, -0.02, 0.015];
    let w = [1.0, 4.0, 9.0, 400.0, 300.0, 2500.0];
    let f = |x: &[f64]| (0..6).map(|i| w[i] * (x[i] - xs[i]).powi(2)).sum::<f64>() + 1.0;
    let (lo, hi) = ([-1.0, -1.0, -1.0, -0.0524, -0.0524, -0.0524], [1.0, 1.0, 1.0, 0.0524, 0.0524, 0.0524]);
    let r = minimize(f, &[0.0; 6], &lo, &hi, &ImfilOptions::default()).unwrap();
    println!(
        "6-D quadratic: {} evaluations ({} cache hits), error {:.2e}",
        r.evaluations,
        r.cache_hits,
        dist(&r.x, &xs)
    );
    assert!(dist(&r.x, &xs) < 5e-3, "{:?}", r.x);
    assert!((r.f - 1.0).abs() < 1e-3);
    assert!(r.evaluations < 600);
    assert_eq!(r.history.len(), r.evaluations);
}

#[test]
fn rosenbrock() {
    let f = |x: &[f64]| 100.0 * (x[1] - x[0] * x[0]).powi(2) + (1.0 - x[0]).powi(2);
    // A curved valley: quasi-Newton steps overshoot it, so give the line search more halvings, and more scales
    // without the step cap (SQImFil's defaults stop at f ≈ 0.04 here).
    let opt = ImfilOptions {
        scale_depth: 20,
        limit_quasi_newton: false,
        maxfail: 6,
        maxitarm: 10,
        ..ImfilOptions::default()
    };
    let r = minimize(f, &[-1.2, 1.0], &[-2.0, -2.0], &[2.0, 2.0], &opt).unwrap();
    println!("Rosenbrock: f = {:.2e} at {:?} in {} evaluations", r.f, r.x, r.evaluations);
    assert!(r.f < 1e-2, "{r:?}");
    assert!(dist(&r.x, &[1.0, 1.0]) < 0.2);
}

#[test]
fn noisy_quadratic() {
    let mut rng = Rng::new(5);
    let xs = [0.25, -0.4, 0.1];
    let f = move |x: &[f64]| (0..3).map(|i| (x[i] - xs[i]).powi(2)).sum::<f64>() + 1e-3 * rng.normal();
    let r = minimize(f, &[0.0; 3], &[-1.0; 3], &[1.0; 3], &ImfilOptions::default()).unwrap();
    println!("noisy quadratic: error {:.3} in {} evaluations", dist(&r.x, &xs), r.evaluations);
    // Noise of 1e-3 in f limits accuracy to about √1e-3 ≈ 0.03.
    assert!(dist(&r.x, &xs) < 0.1, "{:?}", r.x);
}

#[test]
fn rough_function_with_many_local_minima() {
    // A bowl with a high-frequency ripple: implicit filtering steps over ripples at coarse scales.
    let f = |x: &[f64]| {
        let q: f64 = x.iter().map(|v| (v - 0.3).powi(2)).sum();
        q + 0.01 * x.iter().map(|v| (60.0 * v).cos()).sum::<f64>() + 0.02
    };
    let r = minimize(f, &[-0.8, 0.9], &[-1.0, -1.0], &[1.0, 1.0], &ImfilOptions::default()).unwrap();
    println!("rough bowl: minimum at {:?}, f {:.4}", r.x, r.f);
    assert!(dist(&r.x, &[0.3, 0.3]) < 0.1, "{:?}", r.x);
}

#[test]
fn bounds_active_at_the_optimum() {
    // The unconstrained minimum (2, −3) lies outside the box: the solution sits on its corner (1, −1).
    let f = |x: &[f64]| (x[0] - 2.0).powi(2) + (x[1] + 3.0).powi(2);
    let r = minimize(f, &[0.0, 0.0], &[-1.0, -1.0], &[1.0, 1.0], &ImfilOptions::default()).unwrap();
    assert!(dist(&r.x, &[1.0, -1.0]) < 1e-9, "{:?}", r.x);
    assert!(r.x.iter().all(|v| (-1.0..=1.0).contains(v)));
}

#[test]
fn budget_cache_and_bad_input() {
    let mut calls = 0;
    let f = |x: &[f64]| {
        calls += 1;
        x.iter().map(|v| v * v).sum::<f64>()
    };
    let r = minimize(f, &[0.5, 0.5], &[-1.0; 2], &[1.0; 2], &ImfilOptions { budget: 15, ..ImfilOptions::default() })
        .unwrap();
    assert_eq!(r.stop, StopReason::Budget);
    assert_eq!(calls, r.evaluations, "every evaluation is a distinct point thanks to the cache");
    assert!(r.evaluations <= 15 + 2 * 2 + 4);
    assert!(minimize(|_| 0.0, &[2.0], &[-1.0], &[1.0], &ImfilOptions::default()).is_err());
    assert!(minimize(|_| 0.0, &[0.0], &[1.0], &[1.0], &ImfilOptions::default()).is_err());
    // A function that fails (NaN) at some points is steered away from them.
    let r = minimize(
        |x| if x[0] < 0.0 { f64::NAN } else { (x[0] - 0.5).powi(2) },
        &[0.1],
        &[-1.0],
        &[1.0],
        &ImfilOptions::default(),
    )
    .unwrap();
    assert!((r.x[0] - 0.5).abs() < 1e-2, "{:?}", r.x);
}
