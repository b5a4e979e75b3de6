//! The lifted matrix G of eq. (14): structure, ordering, and agreement of its two forms.

use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use rehab_ilc::model::{FirstOrderChannel, InitialState, LiftedSystem, StateSpace};

#[test]
fn paper_g_has_the_documented_entries() {
    let sys = LiftedSystem::paper(71, 0.1).unwrap();
    assert_eq!(sys.initial_state(), InitialState::AtRest);
    let g = sys.dense();
    assert_eq!(g.shape(), (142, 142));
    // M(k) from alpha(i), i >= 1: b a^(k-1-i), a = exp(-0.1/0.1), b = -11.45 (1 - a)
    let a = (-1.0f64).exp();
    let b = -11.45 * (1.0 - a);
    assert!((g[(2 * 2, 2)] - b).abs() < 1e-12);
    assert!((g[(2 * 5, 2 * 2)] - b * a.powi(2)).abs() < 1e-12);
    // the first column: the cycle starts at rest at u(0), so alpha(0) holds M at its static
    // gain through samples 0 and 1 and then decays, K a^(k-1)
    assert!((g[(0, 0)] + 11.45).abs() < 1e-12);
    assert!((g[(2, 0)] + 11.45).abs() < 1e-12);
    assert!((g[(2 * 4, 0)] + 11.45 * a.powi(3)).abs() < 1e-12);
    assert!((g[(1, 1)] + 600.0).abs() < 1e-9 && (g[(3, 1)] + 600.0).abs() < 1e-9);
    // no input but u(0) reaches sample 0 (relative degree one otherwise)
    assert!((2..142).all(|j| g[(0, j)] == 0.0 && g[(1, j)] == 0.0));
    // Theta(k) from y(i): tau = 0.01 s, so one sample later almost the full gain -600
    let at = (-10.0f64).exp();
    assert!((g[(2 * 3 + 1, 2 * 2 + 1)] - (-600.0 * (1.0 - at))).abs() < 1e-9);
    // channels are decoupled: alpha never reaches Theta, y never reaches M
    for k in 0..71 {
        for i in 0..71 {
            assert_eq!(g[(2 * k + 1, 2 * i)], 0.0);
            assert_eq!(g[(2 * k, 2 * i + 1)], 0.0);
        }
    }
    // strictly lower block-triangular (but for the first block) and Toeplitz off column 0
    for k in 0..71 {
        for i in k.max(1)..71 {
            assert_eq!(g.view((2 * k, 2 * i), (2, 2)).norm(), 0.0);
        }
    }
    assert_eq!(g[(2 * 10, 2 * 4)], g[(2 * 20, 2 * 14)]);
    // static gain: a unit step in alpha settles at -11.45 Nm; a constant input is a rest
    let step = DVector::from_fn(142, |i, _| if i % 2 == 0 { 1.0 } else { 0.0 });
    let held = &g * step;
    assert!((0..71).all(|k| (held[2 * k] + 11.45).abs() < 1e-12));
    // eq. (14) as printed: zero first block row
    let printed = sys.starting(InitialState::Zero).unwrap().dense();
    assert!(printed.rows(0, 2).iter().all(|&v| v == 0.0));
    assert!((printed[(2, 0)] - b).abs() < 1e-12);
    assert!((printed.columns(2, 140) - g.columns(2, 140)).amax() == 0.0);
}

/// Runs a decoupled first-order plant that starts each cycle at rest at u(0): the plants'
/// convention (`plant::LinearPlant`, `plant::LegPressPatient`), written out independently.
fn at_rest(channels: &[FirstOrderChannel], ts: f64, u: &DVector<f64>) -> DVector<f64> {
    let l = channels.len();
    let n1 = u.len() / l;
    let mut y = DVector::zeros(u.len());
    for (c, ch) in channels.iter().enumerate() {
        let a = (-ts / ch.tau).exp();
        let mut x = ch.gain * u[c];
        for k in 0..n1 {
            if k > 0 {
                x = a * x + ch.gain * (1.0 - a) * u[(k - 1) * l + c];
            }
            y[k * l + c] = x;
        }
    }
    y
}

proptest! {
    /// The lifted model predicts a plant that starts at rest at u(0) exactly, from sample 0 on:
    /// `y(u2) - y(u1) = G (u2 - u1)` (eq. 14 as printed misses samples 0 and 1 of a changed u(0)).
    #[test]
    fn g_predicts_a_plant_starting_at_rest(
        k_m in -20.0f64..-2.0, tau_m in 0.02f64..0.5, k_t in -1200.0f64..-200.0,
        tau_t in 0.005f64..0.2, samples in 2usize..40,
        u1 in prop::collection::vec(-1.0f64..1.0, 80), u2 in prop::collection::vec(-1.0f64..1.0, 80),
    ) {
        let ch = [FirstOrderChannel { gain: k_m, tau: tau_m }, FirstOrderChannel { gain: k_t, tau: tau_t }];
        let sys = LiftedSystem::from_channels(&ch, samples, 0.1).unwrap();
        let (a, b) = (
            DVector::from_fn(2 * samples, |i, _| u1[i]),
            DVector::from_fn(2 * samples, |i, _| u2[i]),
        );
        let measured = at_rest(&ch, 0.1, &b) - at_rest(&ch, 0.1, &a);
        let predicted = sys.apply(&(&b - &a));
        let scale = 1.0 + measured.amax();
        prop_assert!((&measured - &predicted).amax() < 1e-10 * scale,
            "{} vs {}", measured, predicted);
        prop_assert!((sys.dense() * (&b - &a) - predicted).amax() < 1e-10 * scale);
    }
}

#[test]
fn a_model_without_rest_is_refused_at_rest_and_accepted_from_zero() {
    // an integrator (A = 1) has no steady state to start a cycle at
    let ss = StateSpace::new(
        DMatrix::identity(1, 1),
        DMatrix::identity(1, 1),
        DMatrix::identity(1, 1),
    )
    .unwrap();
    assert!(LiftedSystem::new(ss.clone(), 5, 0.1).is_err());
    assert!(LiftedSystem::with_initial_state(ss, 5, 0.1, InitialState::Zero).is_ok());
}

#[test]
fn first_order_channels_equal_their_state_space_form() {
    let ch = [
        FirstOrderChannel {
            gain: 2.0,
            tau: 0.3,
        },
        FirstOrderChannel {
            gain: -5.0,
            tau: 0.05,
        },
    ];
    let a = DMatrix::from_diagonal(&DVector::from_vec(vec![
        (-0.1f64 / 0.3).exp(),
        (-0.1f64 / 0.05).exp(),
    ]));
    let b = DMatrix::from_diagonal(&DVector::from_vec(vec![
        2.0 * (1.0 - (-0.1f64 / 0.3).exp()),
        -5.0 * (1.0 - (-0.1f64 / 0.05).exp()),
    ]));
    let ss = StateSpace::new(a, b, DMatrix::identity(2, 2)).unwrap();
    let g1 = LiftedSystem::from_channels(&ch, 9, 0.1).unwrap().dense();
    let g2 = LiftedSystem::new(ss, 9, 0.1).unwrap().dense();
    assert!((g1 - g2).amax() < 1e-14);
}

#[test]
fn invalid_models_are_refused() {
    assert!(LiftedSystem::paper(1, 0.1).is_err());
    assert!(LiftedSystem::paper(71, 0.0).is_err());
    assert!(LiftedSystem::from_channels(
        &[FirstOrderChannel {
            gain: 1.0,
            tau: -1.0
        }],
        5,
        0.1
    )
    .is_err());
    assert!(StateSpace::new(
        DMatrix::zeros(2, 2),
        DMatrix::zeros(3, 1),
        DMatrix::zeros(1, 2)
    )
    .is_err());
}

fn matrix(rows: usize, cols: usize, v: &[f64]) -> DMatrix<f64> {
    DMatrix::from_fn(rows, cols, |i, j| v[(i * cols + j) % v.len()])
}

proptest! {
    /// Decoupled first-order channels take the per-channel recursion: it equals the dense G
    /// too, from rest and from zero.
    #[test]
    fn the_per_channel_recursion_equals_dense_g(
        gains in prop::collection::vec(-300.0f64..300.0, 1..4),
        tau in 0.01f64..1.0, samples in 2usize..40,
        du in prop::collection::vec(-1.0f64..1.0, 120),
    ) {
        let channels: Vec<FirstOrderChannel> = gains
            .iter()
            .enumerate()
            .map(|(i, &gain)| FirstOrderChannel { gain, tau: tau * (1.0 + i as f64) })
            .collect();
        let l = channels.len();
        let u = DVector::from_fn(l * samples, |i, _| du[i % du.len()]);
        let sys = LiftedSystem::from_channels(&channels, samples, 0.1).unwrap();
        for initial in [InitialState::AtRest, InitialState::Zero] {
            let sys = sys.starting(initial).unwrap();
            let expected = sys.dense() * &u;
            let scale = expected.amax().max(1.0);
            prop_assert!((expected - sys.apply(&u)).amax() < 1e-12 * scale);
        }
    }

    /// For any MIMO (A, B, C), any N: the recursion equals the dense G, and G's blocks are the
    /// Markov parameters C A^(k-1-i) B.
    #[test]
    fn recursion_equals_dense_g_for_any_mimo_model(
        n in 1usize..4, l in 1usize..3, m in 1usize..3, samples in 2usize..15,
        vals in prop::collection::vec(-0.6f64..0.6, 16),
        du in prop::collection::vec(-1.0f64..1.0, 45),
    ) {
        // A scaled to spectral norm below 0.9: a rest exists and is well conditioned
        let a = matrix(n, n, &vals);
        let a = &a * (0.9 / (a.norm() + 1e-9)).min(1.0);
        let ss = StateSpace::new(a, matrix(n, l, &vals[3..]), matrix(m, n, &vals[7..])).unwrap();
        let u = DVector::from_fn(l * samples, |i, _| du[i % du.len()]);
        for initial in [InitialState::AtRest, InitialState::Zero] {
            let sys = LiftedSystem::with_initial_state(ss.clone(), samples, 0.05, initial).unwrap();
            let g = sys.dense();
            prop_assert_eq!(g.shape(), (m * samples, l * samples));
            prop_assert!((&g * &u - sys.apply(&u)).amax() < 1e-12);
            if samples > 3 {
                // Markov parameters off the first column: block (3, 1) = C A B
                let expected = &ss.c * &ss.a * &ss.b;
                let block = g.view((3 * m, l), (m, l)).clone_owned();
                prop_assert!((block - expected).amax() < 1e-12);
                // the first column: C A^(k-1) X0 B, X0 = (I - A)^-1 at rest, I from zero
                let x0 = sys.initial_input_map();
                let expected = &ss.c * &ss.a * &ss.a * x0 * &ss.b;
                let block = g.view((3 * m, 0), (m, l)).clone_owned();
                prop_assert!((block - expected).amax() < 1e-10);
            }
        }
    }
}
