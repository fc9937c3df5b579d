//! Identification of the payload from a move under any controller (issue 28): a bank of
//! payload models, each predicting the wrist torque from the measured joint angle, and the
//! payload whose prediction errs least.
//!
//! Why this works under damping: the wrist sensor sits between the hub and the beam, so the
//! torque it measures is the beam's answer to the motion of its root, τ = −(I_p θ̈ + aᵀq̈),
//! with M q̈ + D q̇ + K q = −a θ̈ — a system whose input is the joint's angle, which the
//! encoder measures, whatever law drives the hub. The controller closes its loop around the
//! hub, not inside the beam: fed the measured angle, each model of the bank is an output-error
//! predictor of that open subsystem (the prediction-error method on data under feedback,
//! Ljung 1999 ch. 13, with the loop's input measured rather than reconstructed), and the
//! payload is the model with the least squared error. The feedback from the torque to the
//! angle (the torque-feedback hold, the damping designs) correlates the angle with the torque
//! sensor's noise, which biases such a fit by the noise's share of the torque: at 2 mN·m
//! against the 0.3–4 N·m of a move, not measurably (tests/bank.rs).
//!
//! A move is what excites it (the 40° move swings the root torque by ±4 N·m): the first move
//! after a payload change identifies the payload while the move is still ringing out, shaped
//! for a band or not, PD or damping holding it, where the ARX fit on the free decay
//! ([`crate::ident`]) needs the beam left ringing under PD.
//!
//! Both signals go through the same low-pass as the ARX fit (four stages at 6 Hz, which take
//! the beam's second mode, the encoder's quantization and the sensor's noise out; a linear
//! filter on both sides keeps the relation), the angle's acceleration is the filtered angle's
//! second difference, and each model is its payload's physical model (`truth.modes` assumed
//! modes, the accelerometer at the tip, the payload at `truth.added_mass_position`) sampled
//! with a zero-order hold on that acceleration. Errors are summed with a forgetting factor
//! (a window of [`BankConfig::window_s`]).
//!
//! Off the real-time path: allocates at construction, then works in place (every candidate a
//! fixed-size state).

use flexdamp_model::config::{ConfigError, RigConfig};
use flexdamp_model::physical::PhysicalModel;
use flexdamp_msg::PayloadEstimate;
use nalgebra::{DMatrix, DVector};

/// The bank's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BankConfig {
    /// The rate the samples come at (Hz).
    pub sample_rate_hz: f64,
    /// The candidates: from 0 to `max_g` in steps of `step_g` (g).
    pub max_g: f64,
    /// The spacing of the candidates (g).
    pub step_g: f64,
    /// The assumed modes of each model.
    pub modes: usize,
    /// The errors' memory (s): the forgetting factor's time constant.
    pub window_s: f64,
    /// An estimate needs the filtered joint acceleration's RMS over the window above this
    /// (rad/s²): a move, not a joint at rest.
    pub min_excitation_rad_s2: f64,
    /// The best model must explain this share of the filtered torque's energy.
    pub min_fit: f64,
    /// The estimate's standard error (g) at which the confidence is e⁻¹.
    pub sigma_scale_g: f64,
}

impl BankConfig {
    /// For the rig of `cfg`: 0–600 g in 10 g steps, two modes (the low-pass leaves no more), a
    /// 1.5 s window, 5 rad/s² of joint acceleration (a 40° move has 30–180), 90 % of the
    /// torque explained, confidence e⁻¹ at a 10 g standard error.
    pub fn for_rig(cfg: &RigConfig) -> Self {
        BankConfig {
            sample_rate_hz: cfg.model.sample_rate_hz,
            max_g: 600.0,
            step_g: 10.0,
            modes: 2,
            window_s: 1.5,
            min_excitation_rad_s2: 5.0,
            min_fit: 0.9,
            sigma_scale_g: 10.0,
        }
    }
}

/// The common low-pass (as the ARX fit's, [`crate::ident`]): four first-order stages (Hz).
const LOWPASS_HZ: f64 = 6.0;
const STAGES: usize = 4;
/// Samples after a clipped torque whose filtered value still carries it (the four stages'
/// memory, ~5 samples each at 6 Hz and 200 Hz; as the ARX fit's). Measured: counted, the
/// clipped peaks of a short shaped move read 45 g as 39 g.
const TAINT: u32 = 30;
/// The most assumed modes a model holds (its state is 2 × this).
const MAX_MODES: usize = 3;
const NX: usize = 2 * MAX_MODES;

/// One payload's model: x[k+1] = A x[k] + B w[k], τ̂[k] = C x[k] + D w[k], w the joint's
/// acceleration, x = [q, q̇] (zero-padded to [`NX`]).
#[derive(Debug, Clone)]
struct Candidate {
    mass_g: f64,
    a: [[f64; NX]; NX],
    b: [f64; NX],
    c: [f64; NX],
    d: f64,
    x: [f64; NX],
    /// The errors' discounted sum of squares, and their discounted products with the
    /// acceleration (the feedthrough's share, [`Candidate::fitted_sse`]).
    sse: f64,
    sew: f64,
}

impl Candidate {
    /// The squared error left once the best extra feedthrough β (τ̂ + β w) is taken out:
    /// SSE − (Σ e w)²/Σ w². The rigid-body term −I_p θ̈ dominates the torque of a move, and
    /// what the samples make of it is not the beam's: the hub's acceleration decays within
    /// each period of the held voltage (the back-EMF over the inertia, a time constant of
    /// 20 ms against the 5 ms period), so the torque sampled at a period's end sees less of
    /// it than the angle's second difference says. Fitted on the whole term, a short shaped
    /// move read 45 g as 39 g at 200 Hz and as 44 g at 1 kHz; with β free, the payload comes
    /// from the beam's own response, its mode.
    fn fitted_sse(&self, sww: f64) -> f64 {
        if sww > 0.0 {
            (self.sse - self.sew * self.sew / sww).max(0.0)
        } else {
            self.sse
        }
    }
}

/// The bank of payload models, fed every sample (angle, tared torque).
#[derive(Debug, Clone)]
pub struct PayloadBank {
    cfg: BankConfig,
    candidates: Vec<Candidate>,
    alpha: f64,
    /// Per-sample forgetting factor.
    lambda: f64,
    lowpass: [(f64, f64); STAGES],
    /// The filtered angle at k−2, k−1, k (rad), the filtered torque at k−2, k−1 (N·m), and
    /// the acceleration centred at k−2 (rad/s²).
    theta: [f64; 3],
    tau: [f64; 2],
    w_prev: f64,
    seen: u64,
    /// Samples still not counted after a clipped torque.
    tainted: u32,
    /// Discounted sums: the filtered torque's energy, the acceleration's, samples.
    torque_energy: f64,
    excitation: f64,
    weight: f64,
    /// The counted accelerations' discounted energy.
    sww: f64,
    /// The clamped-root first mode of each candidate, for the estimate's mode (Hz).
    map: flexdamp_model::payload::PayloadMap,
    ts: f64,
}

impl PayloadBank {
    /// Builds every candidate's model. Not real-time.
    pub fn new(rig: &RigConfig, cfg: BankConfig) -> Result<Self, ConfigError> {
        flexdamp_model::config::positive("step_g", cfg.step_g, "a step > 0 g")?;
        flexdamp_model::config::positive("max_g", cfg.max_g, "a mass > 0 g")?;
        flexdamp_model::config::positive("window_s", cfg.window_s, "a window > 0 s")?;
        if !(1..=MAX_MODES).contains(&cfg.modes) {
            return Err(flexdamp_model::config::invalid(
                "modes",
                cfg.modes as f64,
                &format!("1 to {MAX_MODES} assumed modes"),
            ));
        }
        let ts = 1.0 / cfg.sample_rate_hz;
        let n = (cfg.max_g / cfg.step_g).round() as usize;
        let mut candidates = Vec::with_capacity(n + 1);
        for i in 0..=n {
            let mass_g = i as f64 * cfg.step_g;
            candidates.push(candidate(rig, cfg.modes, mass_g, ts)?);
        }
        let map = flexdamp_model::payload::PayloadMap::new(rig, rig.truth.modes, cfg.max_g, 5.0)?;
        Ok(PayloadBank {
            alpha: 1.0 - (-2.0 * std::f64::consts::PI * LOWPASS_HZ * ts).exp(),
            lambda: (-ts / cfg.window_s).exp(),
            cfg,
            candidates,
            lowpass: [(0.0, 0.0); STAGES],
            theta: [0.0; 3],
            tau: [0.0; 2],
            w_prev: 0.0,
            seen: 0,
            tainted: 0,
            torque_energy: 0.0,
            excitation: 0.0,
            weight: 0.0,
            sww: 0.0,
            map,
            ts,
        })
    }

    /// The settings.
    pub fn config(&self) -> &BankConfig {
        &self.cfg
    }

    /// Forgets everything (a new payload, a gap in the samples): the filter and every model
    /// start again from rest. Real-time: yes (no allocation).
    pub fn reset(&mut self) {
        self.seen = 0;
        self.tainted = 0;
        self.lowpass = [(0.0, 0.0); STAGES];
        self.theta = [0.0; 3];
        self.tau = [0.0; 2];
        self.w_prev = 0.0;
        self.torque_energy = 0.0;
        self.excitation = 0.0;
        self.weight = 0.0;
        self.sww = 0.0;
        for c in &mut self.candidates {
            c.x = [0.0; NX];
            c.sse = 0.0;
            c.sew = 0.0;
        }
    }

    /// One sample: the joint angle (rad) and the tared wrist torque (N·m); `torque_ok` false
    /// for a torque at the sensor's full scale (the models still follow the angle, the error
    /// is not counted). Non-finite values reset the bank. Real-time: yes (no allocation).
    pub fn push(&mut self, angle_rad: f64, torque_nm: f64, torque_ok: bool) {
        if !(angle_rad.is_finite() && torque_nm.is_finite()) {
            self.reset();
            return;
        }
        if self.seen == 0 {
            // Start the filter at the first sample: no step into it.
            self.lowpass = [(angle_rad, torque_nm); STAGES];
            self.theta = [angle_rad; 3];
            self.tau = [torque_nm; 2];
        }
        let (mut th, mut tq) = (angle_rad, torque_nm);
        for s in &mut self.lowpass {
            s.0 += self.alpha * (th - s.0);
            s.1 += self.alpha * (tq - s.1);
            th = s.0;
            tq = s.1;
        }
        self.theta = [self.theta[1], self.theta[2], th];
        // The torque is sampled just before each DAC write: it holds the acceleration of the
        // period that ends there, where the angle's second difference centred on a sample
        // holds the mean of the two periods about it. So the mean of two torques is compared
        // (measured: one torque alone, half a period off, read 45 g as 39 g once a move's
        // rigid-body torque dominates).
        let tau_then = 0.5 * (self.tau[0] + self.tau[1]);
        self.tau = [self.tau[1], tq];
        if !torque_ok {
            // The filter's memory, and the two samples of delay to the compared torque.
            self.tainted = TAINT + 2;
        }
        let torque_ok = self.tainted == 0;
        self.tainted = self.tainted.saturating_sub(1);
        self.seen += 1;
        if self.seen < 3 {
            return;
        }
        // The acceleration centred at k−1; the model steps from k−2 to k−1 on the mean of
        // the two centred at either end (the period's own mean acceleration), and its output
        // at k−2 is compared with the torques about it.
        let w = (self.theta[2] - 2.0 * self.theta[1] + self.theta[0]) / (self.ts * self.ts);
        let (w_then, w_step) = (self.w_prev, 0.5 * (self.w_prev + w));
        self.w_prev = w;
        if self.seen < 4 {
            return;
        }
        let counted = torque_ok && self.seen > 4;
        let lambda = self.lambda;
        self.excitation = lambda * self.excitation + w_then * w_then;
        if counted {
            self.torque_energy = lambda * self.torque_energy + tau_then * tau_then;
            self.weight = lambda * self.weight + 1.0;
            self.sww = lambda * self.sww + w_then * w_then;
        }
        for c in &mut self.candidates {
            let mut y = c.d * w_then;
            for (ci, xi) in c.c.iter().zip(&c.x) {
                y += ci * xi;
            }
            if counted {
                let e = tau_then - y;
                c.sse = lambda * c.sse + e * e;
                c.sew = lambda * c.sew + e * w_then;
            }
            let mut next = [0.0; NX];
            for (i, row) in c.a.iter().enumerate() {
                next[i] = c.b[i] * w_step + row.iter().zip(&c.x).map(|(a, x)| a * x).sum::<f64>();
            }
            c.x = next;
        }
    }

    /// The newest estimate at sample time `t_ns`, or None before any data. Its confidence is
    /// 0 without excitation or when the best model explains too little of the torque, and
    /// otherwise e^(−σ/`sigma_scale_g`), σ the estimate's standard error from the curvature of
    /// the errors about the best candidate. Not real-time (cheap: a scan of the bank).
    pub fn estimate(&self, t_ns: u64) -> Option<PayloadEstimate> {
        if !(self.weight > 0.0) {
            return None;
        }
        let sse: Vec<f64> = self
            .candidates
            .iter()
            .map(|c| c.fitted_sse(self.sww))
            .collect();
        let (best, &best_sse) = sse.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
        // A parabola through the best and its neighbours; at the bank's lightest candidate
        // (no payload) through it and the next two, its vertex no lighter than it.
        let n = self.candidates.len();
        if n < 3 {
            return None;
        }
        let mid = best.clamp(1, n - 2);
        let (l, m, r) = (sse[mid - 1], sse[mid], sse[mid + 1]);
        let h = self.cfg.step_g;
        let den = l - 2.0 * m + r;
        let vertex = if den > 0.0 { 0.5 * (l - r) / den } else { 0.0 };
        let mass_g = (self.candidates[mid].mass_g + vertex.clamp(-1.0, 1.0) * h)
            .clamp(self.candidates[0].mass_g, self.candidates[n - 1].mass_g);
        let curvature = den / (h * h);
        let samples = self.weight;
        let rms_excitation = (self.excitation / samples.max(1.0)).sqrt();
        let fit = 1.0 - best_sse / self.torque_energy.max(1e-300);
        // SSE(m) ≈ SSE₀ + κ (m − m₀)²: with σ_e² = SSE₀/N the mass's variance is σ_e²/κ.
        let sigma_g = if curvature > 0.0 {
            ((best_sse / samples.max(1.0)) / curvature).sqrt()
        } else {
            f64::INFINITY
        };
        let excited = rms_excitation >= self.cfg.min_excitation_rad_s2;
        let confidence = if excited && fit >= self.cfg.min_fit && sigma_g.is_finite() {
            (-sigma_g / self.cfg.sigma_scale_g).exp()
        } else {
            0.0
        };
        // At the bank's heaviest candidate the payload may be heavier still.
        let inside = best + 1 < n;
        Some(PayloadEstimate {
            t_ns,
            first_mode_hz: self.map.mode_hz(mass_g),
            damping_ratio: 0.0,
            added_mass_g: mass_g,
            confidence: if inside { confidence } else { 0.0 },
            mass_valid: u32::from(inside),
            _reserved: 0,
        })
    }

    /// The discounted squared error of each candidate (g, error, its feedthrough fitted):
    /// for tests and figures.
    pub fn errors(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.candidates
            .iter()
            .map(|c| (c.mass_g, c.fitted_sse(self.sww)))
    }
}

/// The model of `mass_g`: the root-driven beam of `modes` assumed modes, on the joint's
/// acceleration, sampled with a zero-order hold at `ts`. Not real-time.
fn candidate(
    rig: &RigConfig,
    modes: usize,
    mass_g: f64,
    ts: f64,
) -> Result<Candidate, ConfigError> {
    let m = PhysicalModel::with_payload(rig, modes, mass_g * 1e-3)?;
    let n = m.modes;
    let held = m.joint_held();
    let (mqq, kqq, dqq) = (held.mass, held.stiffness, held.damping);
    let a_c = m.coupling.clone();
    let singular = || {
        flexdamp_model::config::invalid(
            "added_mass_g",
            mass_g,
            "a beam mass matrix that can be inverted",
        )
    };
    let minv = mqq.try_inverse().ok_or_else(singular)?;
    // ẋ = F x + G w with x = [q, q̇]; τ = −(I_p w + aᵀq̈).
    let mut f = DMatrix::zeros(2 * n, 2 * n);
    let mut g = DMatrix::zeros(2 * n, 1);
    let mk = &minv * &kqq;
    let md = &minv * &dqq;
    let ma: DVector<f64> = &minv * &a_c;
    for i in 0..n {
        f[(i, n + i)] = 1.0;
        for j in 0..n {
            f[(n + i, j)] = -mk[(i, j)];
            f[(n + i, n + j)] = -md[(i, j)];
        }
        g[(n + i, 0)] = -ma[i];
    }
    let (ad, bd) = flexdamp_design::c2d_zoh(&f, &g, ts).map_err(|e| {
        flexdamp_model::config::invalid(
            "added_mass_g",
            mass_g,
            &format!("a model that can be sampled ({e})"),
        )
    })?;
    let mut cand = Candidate {
        mass_g,
        a: [[0.0; NX]; NX],
        b: [0.0; NX],
        c: [0.0; NX],
        // aᵀ M⁻¹ a − I_p.
        d: a_c.dot(&ma) - m.payload_inertia_kg_m2,
        x: [0.0; NX],
        sse: 0.0,
        sew: 0.0,
    };
    // τ = aᵀM⁻¹K q + aᵀM⁻¹D q̇ + (aᵀM⁻¹a − I_p) w.
    let ck = a_c.transpose() * &mk;
    let cd = a_c.transpose() * &md;
    for i in 0..2 * n {
        cand.b[i] = bd[(i, 0)];
        for j in 0..2 * n {
            cand.a[i][j] = ad[(i, j)];
        }
    }
    for j in 0..n {
        cand.c[j] = ck[(0, j)];
        cand.c[n + j] = cd[(0, j)];
    }
    Ok(cand)
}
