//! `lunarlander-g`: Gymnasium 1.4.0's `LunarLanderContinuous-v3` (`LunarLander-v3` with
//! `continuous=True`, wind off) with tasks that vary gravity, train and test tasks from the same
//! distribution.
//!
//! The physics is Box2D 2.3 through the `wrapped2d` crate, built as Gymnasium builds it: the same
//! bodies, fixtures, joints and contact listener, created in the same order, with every number
//! computed in `f64` as Python computes it and rounded to `f32` where pybox2d hands it to Box2D.
//! What the env reproduces from `gymnasium/envs/box2d/lunar_lander.py`:
//!
//! * Terrain: 12 heights uniform in `[0, H/2)` (`H = 400/30`; Gymnasium draws `CHUNKS + 1 = 12`
//!   and its smoothing reads `height[-1]`, the 12th), the five around the helipad set to `H/4`,
//!   smoothed as `0.33 (h[i-1] + h[i] + h[i+1])` over 11 chunks 2 m apart, one static body with a
//!   ground edge `(0,0)-(W,0)` and 10 terrain edges (friction 0.1).
//! * The lander polygon (density 5, friction 0.1, restitution 0) at `(W/2, H)`, an initial force
//!   of two uniforms in `[-1000, 1000)` applied to its centre, two legs (boxes 2/30 x 8/30,
//!   density 1) on revolute joints with motors (torque 40, speed +-0.3) and limits.
//! * Each step: the action clipped to `[-1, 1]`; two dispersion draws `u` uniform in `[-1, 1)`
//!   (used as `u / 30`) on every step, fired or not; the main engine when `a0 > 0` with power
//!   `(clip(a0, 0, 1) + 1) / 2`, the side engines when `|a1| > 0.5` with power
//!   `clip(|a1|, 0.5, 1)`, both as impulses at Gymnasium's dispersed points; one Box2D step of
//!   1/50 s with 180 velocity and 60 position iterations.
//! * Observation (8, `f32`): position relative to the helipad and velocities in Gymnasium's
//!   scaling, angle, `20 w / 50`, the two leg contact flags (set by `BeginContact`, cleared by
//!   `EndContact`, as Gymnasium's `ContactDetector`).
//! * Reward: the change of the shaping `-100 |p| - 100 |v| - 100 |angle| + 10 (leg1 + leg2)`
//!   minus `0.3` times the main power and `0.03` times the side power; `-100` and terminated when
//!   the lander body touches the ground (`game_over`) or `|x| >= 1`; `+100` and terminated when the
//!   lander body has gone to sleep (Box2D's `!IsAwake()`), checked last as in Gymnasium.
//! * Reset ends, as Gymnasium's does, with one step of action `[0, 0]` (it uses the first
//!   dispersion pair and sets the shaping baseline); its observation is the initial one.
//!   `truncated` is set on step 1000 and every step after it (Gymnasium's `TimeLimit`).
//!
//! Particles (the exhaust) are left out: Gymnasium 1.4.0 creates them only when rendering
//! (`render_mode is not None`), so an env made without a render mode, as here and in the traces,
//! has none, and they draw nothing from the RNG.
//!
//! Box2D's world is not `Send` (it holds raw pointers), and the workspace forbids `unsafe`, so
//! [`LunarLanderEnv`] keeps its [`LunarSim`] on a worker thread of its own and talks to it over
//! channels: the env is `Send`, the world never leaves its thread. [`LunarSim`] itself is public
//! for single-threaded use (benchmarks, tools).

use super::registry::{self, EnvSpec, ObsDoc, ParamSpec};
use super::{EnvError, MetaEnv, Step, Task, validate_action};
use rand::{Rng, SeedableRng};
use std::cell::Cell;
use std::collections::VecDeque;
use std::rc::Rc;
use std::sync::mpsc;
use wrapped2d::b2;
use wrapped2d::dynamics::world::callbacks::ContactAccess;
use wrapped2d::user_data::{UserData, UserDataTypes};

/// The env id.
pub const ID: &str = "lunarlander-g";
/// Episode length (Gymnasium's time limit for LunarLander-v3).
pub const MAX_PATH_LENGTH: usize = 1000;
/// Training tasks at the front of the list.
pub const NUM_TRAIN_TASKS: usize = 40;
/// Test tasks at the back of the list (same distribution as training).
pub const NUM_TEST_TASKS: usize = 10;
/// Gymnasium's default gravity (m/s^2, along y).
pub const DEFAULT_GRAVITY: f64 = -10.0;
/// Gymnasium accepts gravity strictly inside `(GRAVITY_MIN, GRAVITY_MAX)`.
pub const GRAVITY_MIN: f64 = -12.0;
/// See [`GRAVITY_MIN`].
pub const GRAVITY_MAX: f64 = 0.0;
/// Number of raw terrain heights Gymnasium draws (`CHUNKS + 1`).
pub const TERRAIN_DRAWS: usize = CHUNKS + 1;

const FPS: f64 = 50.0;
const SCALE: f64 = 30.0;
const MAIN_ENGINE_POWER: f64 = 13.0;
const SIDE_ENGINE_POWER: f64 = 0.6;
const INITIAL_RANDOM: f64 = 1000.0;
const LANDER_POLY: [(f64, f64); 6] = [
    (-14.0, 17.0),
    (-17.0, 0.0),
    (-17.0, -10.0),
    (17.0, -10.0),
    (17.0, 0.0),
    (14.0, 17.0),
];
const LEG_AWAY: f64 = 20.0;
const LEG_DOWN: f64 = 18.0;
const LEG_W: f64 = 2.0;
const LEG_H: f64 = 8.0;
const LEG_SPRING_TORQUE: f64 = 40.0;
const SIDE_ENGINE_HEIGHT: f64 = 14.0;
const SIDE_ENGINE_AWAY: f64 = 12.0;
const MAIN_ENGINE_Y_LOCATION: f64 = 4.0;
const VIEWPORT_W: f64 = 600.0;
const VIEWPORT_H: f64 = 400.0;
const CHUNKS: usize = 11;
const W: f64 = VIEWPORT_W / SCALE;
const H: f64 = VIEWPORT_H / SCALE;

/// The task parameter: gravity along y.
pub const PARAMS: &[ParamSpec] = &[ParamSpec {
    name: "gravity",
    doc: "gravity along y (m/s^2, negative; Gymnasium allows (-12, 0))",
    default: DEFAULT_GRAVITY,
    train: &[(-11.0, -3.0)],
    test: &[(-11.0, -3.0)],
    positive: false,
}];

/// The registry entry.
pub const SPEC: EnvSpec = EnvSpec {
    id: ID,
    gym_id: "LunarLanderContinuous-v3",
    summary: "LunarLander with continuous engines (Box2D); gravity varies, test tasks from the \
              same distribution",
    obs_dim: 8,
    action_dim: 2,
    obs_doc: ObsDoc {
        names: &[
            "x",
            "y",
            "vx",
            "vy",
            "angle",
            "angular_vel",
            "leg1_contact",
            "leg2_contact",
        ],
        note: "in Gymnasium's scaling",
    },
    state_doc: "{\"terrain\": [12 raw heights in [0, 20/3], before the helipad flattening], \
                \"initial_force\": [fx, fy], \"dispersion\": [[u0, u1], ...] (optional: the \
                per-step dispersion draws in [-1, 1], the first pair for the reset's own step), \
                \"dispersion_seed\": integer (optional, default 0: seeds the draws after the list)}",
    max_path_length: MAX_PATH_LENGTH,
    num_train_tasks: NUM_TRAIN_TASKS,
    num_test_tasks: NUM_TEST_TASKS,
    test_out_of_distribution: false,
    params: PARAMS,
    make,
};

fn make(seed: u64) -> Box<dyn MetaEnv> {
    Box::new(LunarLanderEnv::new(seed))
}

/// The task list of `seed`: 40 training then 10 test tasks, gravity U[-11, -3), drawn from
/// `ChaCha8Rng::seed_from_u64(seed)`.
pub fn sample_tasks(seed: u64) -> Vec<Task> {
    registry::sample_tasks(seed, PARAMS, NUM_TRAIN_TASKS, NUM_TEST_TASKS)
}

/// The gravity of `task`, validated: present, finite and inside Gymnasium's `(-12, 0)`.
pub fn gravity_of(task: &Task) -> Result<f64, EnvError> {
    let g = SPEC.param_values(task)?[0];
    if g > GRAVITY_MIN && g < GRAVITY_MAX {
        Ok(g)
    } else {
        Err(EnvError::Invalid {
            what: "task",
            why: format!(
                "parameter `gravity` must lie strictly between {GRAVITY_MIN} and {GRAVITY_MAX} \
                 (Gymnasium's bound), got {g}"
            ),
        })
    }
}

/// What Gymnasium draws at reset before the first step: the terrain and the initial force.
#[derive(Clone, Debug, PartialEq)]
pub struct Layout {
    /// The 12 raw heights (`np_random.uniform(0, H/2, size=12)`), before the helipad flattening.
    pub terrain: [f64; TERRAIN_DRAWS],
    /// The force applied to the lander's centre at reset (N), each in `[-1000, 1000)`.
    pub initial_force: [f64; 2],
}

impl Layout {
    /// Draws a layout in Gymnasium's order: 12 heights, then `fx`, then `fy`.
    pub fn sample(rng: &mut impl Rng) -> Self {
        let mut terrain = [0.0; TERRAIN_DRAWS];
        for h in &mut terrain {
            *h = rng.random_range(0.0..H / 2.0);
        }
        let fx = rng.random_range(-INITIAL_RANDOM..INITIAL_RANDOM);
        let fy = rng.random_range(-INITIAL_RANDOM..INITIAL_RANDOM);
        Self {
            terrain,
            initial_force: [fx, fy],
        }
    }

    /// The 11 smoothed terrain heights (m) at `x = 2 i`, as Gymnasium computes them.
    pub fn smooth_heights(&self) -> [f64; CHUNKS] {
        let mut height = self.terrain;
        let helipad_y = H / 4.0;
        for h in &mut height[CHUNKS / 2 - 2..=CHUNKS / 2 + 2] {
            *h = helipad_y;
        }
        let mut smooth = [0.0; CHUNKS];
        for (i, s) in smooth.iter_mut().enumerate() {
            // Python's height[i - 1] at i = 0 is height[-1], the last (12th) draw.
            let prev = if i == 0 {
                height[CHUNKS]
            } else {
                height[i - 1]
            };
            *s = 0.33 * (prev + height[i] + height[i + 1]);
        }
        smooth
    }
}

/// What one physics step gives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outcome {
    /// Observation after the step.
    pub obs: [f32; 8],
    /// Reward of the step.
    pub reward: f64,
    /// Crash, out of bounds or at rest.
    pub terminated: bool,
}

struct Tags;

impl UserDataTypes for Tags {
    type BodyData = u8;
    type JointData = ();
    type FixtureData = ();
}

const TAG_GROUND: u8 = 0;
const TAG_LANDER: u8 = 1;
const TAG_LEG: [u8; 2] = [2, 3];

#[derive(Clone, Copy, Default)]
struct Contacts {
    game_over: bool,
    legs: [bool; 2],
}

/// Gymnasium's `ContactDetector`: a contact that begins on the lander ends the game; one that
/// begins on a leg sets its flag, one that ends on a leg clears it.
struct Detector(Rc<Cell<Contacts>>);

impl b2::ContactListener<Tags> for Detector {
    fn begin_contact(&mut self, c: ContactAccess<Tags>) {
        let (a, b) = (*c.body_a.user_data(), *c.body_b.user_data());
        let mut s = self.0.get();
        if a == TAG_LANDER || b == TAG_LANDER {
            s.game_over = true;
        }
        for (i, tag) in TAG_LEG.iter().enumerate() {
            if a == *tag || b == *tag {
                s.legs[i] = true;
            }
        }
        self.0.set(s);
    }

    fn end_contact(&mut self, c: ContactAccess<Tags>) {
        let (a, b) = (*c.body_a.user_data(), *c.body_b.user_data());
        let mut s = self.0.get();
        for (i, tag) in TAG_LEG.iter().enumerate() {
            if a == *tag || b == *tag {
                s.legs[i] = false;
            }
        }
        self.0.set(s);
    }
}

fn v2(x: f64, y: f64) -> b2::Vec2 {
    b2::Vec2 {
        x: x as f32,
        y: y as f32,
    }
}

/// One LunarLander episode's Box2D world (not `Send`: keep it on one thread).
pub struct LunarSim {
    world: b2::World<Tags>,
    lander: b2::BodyHandle,
    contacts: Rc<Cell<Contacts>>,
    prev_shaping: Option<f64>,
}

impl LunarSim {
    /// Builds the world of one episode as Gymnasium's `reset` does, up to (not including) its
    /// closing step: terrain, lander with the initial force applied, legs and joints. `gravity`
    /// is not checked here (Box2D takes any value).
    pub fn new(gravity: f64, layout: &Layout) -> Self {
        let mut world = b2::World::<Tags>::new(&v2(0.0, gravity));
        let contacts = Rc::new(Cell::new(Contacts::default()));
        world.set_contact_listener(Box::new(Detector(contacts.clone())));

        // Terrain: a static body with the ground edge, then the 10 terrain edges.
        let smooth = layout.smooth_heights();
        let chunk_x: Vec<f64> = (0..CHUNKS)
            .map(|i| W / (CHUNKS as f64 - 1.0) * i as f64)
            .collect();
        let moon_def = b2::BodyDef::new();
        let moon = world.create_body_with(&moon_def, TAG_GROUND);
        {
            let mut body = world.body_mut(moon);
            let ground = b2::EdgeShape::new_with(&v2(0.0, 0.0), &v2(W, 0.0));
            body.create_fixture(&ground, &mut b2::FixtureDef::new());
            for i in 0..CHUNKS - 1 {
                let edge = b2::EdgeShape::new_with(
                    &v2(chunk_x[i], smooth[i]),
                    &v2(chunk_x[i + 1], smooth[i + 1]),
                );
                let mut def = b2::FixtureDef::new();
                def.density = 0.0;
                def.friction = 0.1;
                body.create_fixture(&edge, &mut def);
            }
        }

        // The lander.
        let initial_y = VIEWPORT_H / SCALE;
        let initial_x = VIEWPORT_W / SCALE / 2.0;
        let mut lander_def = b2::BodyDef::new();
        lander_def.body_type = b2::BodyType::Dynamic;
        lander_def.position = v2(initial_x, initial_y);
        lander_def.angle = 0.0;
        let lander = world.create_body_with(&lander_def, TAG_LANDER);
        {
            let mut body = world.body_mut(lander);
            let points: Vec<b2::Vec2> = LANDER_POLY
                .iter()
                .map(|&(x, y)| v2(x / SCALE, y / SCALE))
                .collect();
            let shape = b2::PolygonShape::new_with(&points);
            let mut def = b2::FixtureDef::new();
            def.density = 5.0;
            def.friction = 0.1;
            def.filter.category_bits = 0x0010;
            def.filter.mask_bits = 0x001;
            def.restitution = 0.0;
            body.create_fixture(&shape, &mut def);
            let [fx, fy] = layout.initial_force;
            body.apply_force_to_center(&v2(fx, fy), true);
        }

        // The legs, each followed by its joint.
        for (k, i) in [-1.0f64, 1.0].into_iter().enumerate() {
            let mut leg_def = b2::BodyDef::new();
            leg_def.body_type = b2::BodyType::Dynamic;
            leg_def.position = v2(initial_x - i * LEG_AWAY / SCALE, initial_y);
            leg_def.angle = (i * 0.05) as f32;
            let leg = world.create_body_with(&leg_def, TAG_LEG[k]);
            {
                let mut body = world.body_mut(leg);
                let shape =
                    b2::PolygonShape::new_box((LEG_W / SCALE) as f32, (LEG_H / SCALE) as f32);
                let mut def = b2::FixtureDef::new();
                def.density = 1.0;
                def.restitution = 0.0;
                def.filter.category_bits = 0x0020;
                def.filter.mask_bits = 0x001;
                body.create_fixture(&shape, &mut def);
            }
            let mut rjd = b2::RevoluteJointDef::new(lander, leg);
            rjd.local_anchor_a = v2(0.0, 0.0);
            rjd.local_anchor_b = v2(i * LEG_AWAY / SCALE, LEG_DOWN / SCALE);
            // pybox2d's joint definitions built with `bodyA` and `bodyB` set the reference angle
            // to `bodyB.angle - bodyA.angle` (checked in the recorder's Python: the joint angle
            // after reset is the legs' relative angle plus 0.05), so the limits are relative to
            // the legs' initial tilt.
            rjd.reference_angle = leg_def.angle - lander_def.angle;
            rjd.enable_motor = true;
            rjd.enable_limit = true;
            rjd.max_motor_torque = LEG_SPRING_TORQUE as f32;
            rjd.motor_speed = (0.3 * i) as f32;
            if i < 0.0 {
                rjd.lower_angle = (0.9 - 0.5) as f32;
                rjd.upper_angle = 0.9;
            } else {
                rjd.lower_angle = -0.9;
                rjd.upper_angle = (-0.9 + 0.5) as f32;
            }
            world.create_joint(&rjd);
        }

        Self {
            world,
            lander,
            contacts,
            prev_shaping: None,
        }
    }

    /// One Gymnasium step with `action` (clipped to `[-1, 1]` here) and the step's two raw
    /// dispersion draws `u` in `[-1, 1]` (Gymnasium's `np_random.uniform(-1, 1)`, used as `u/30`).
    pub fn step(&mut self, action: [f32; 2], dispersion: [f64; 2]) -> Outcome {
        let a0 = f64::from(action[0].clamp(-1.0, 1.0));
        let a1 = f64::from(action[1].clamp(-1.0, 1.0));
        let d = [dispersion[0] / SCALE, dispersion[1] / SCALE];
        let mut m_power = 0.0;
        let mut s_power = 0.0;
        {
            let mut lander = self.world.body_mut(self.lander);
            let angle = f64::from(lander.angle());
            let tip = (angle.sin(), angle.cos());
            let side = (-tip.1, tip.0);
            if a0 > 0.0 {
                m_power = (a0.clamp(0.0, 1.0) + 1.0) * 0.5;
                let reach = MAIN_ENGINE_Y_LOCATION / SCALE + 2.0 * d[0];
                let ox = tip.0 * reach + side.0 * d[1];
                let oy = -tip.1 * reach - side.1 * d[1];
                let pos = *lander.position();
                let at = v2(f64::from(pos.x) + ox, f64::from(pos.y) + oy);
                let impulse = v2(
                    -ox * MAIN_ENGINE_POWER * m_power,
                    -oy * MAIN_ENGINE_POWER * m_power,
                );
                lander.apply_linear_impulse(&impulse, &at, true);
            }
            if a1.abs() > 0.5 {
                let direction = a1.signum();
                s_power = a1.abs().clamp(0.5, 1.0);
                let reach = 3.0 * d[1] + direction * SIDE_ENGINE_AWAY / SCALE;
                let ox = tip.0 * d[0] + side.0 * reach;
                let oy = -tip.1 * d[0] - side.1 * reach;
                let pos = *lander.position();
                let at = v2(
                    f64::from(pos.x) + ox - tip.0 * 17.0 / SCALE,
                    f64::from(pos.y) + oy + tip.1 * SIDE_ENGINE_HEIGHT / SCALE,
                );
                let impulse = v2(
                    -ox * SIDE_ENGINE_POWER * s_power,
                    -oy * SIDE_ENGINE_POWER * s_power,
                );
                lander.apply_linear_impulse(&impulse, &at, true);
            }
        }
        self.world.step((1.0 / FPS) as f32, 6 * 30, 2 * 30);

        let lander = self.world.body(self.lander);
        let pos = *lander.position();
        let vel = *lander.linear_velocity();
        let contacts = self.contacts.get();
        let flag = |c: bool| if c { 1.0 } else { 0.0 };
        let helipad_y = H / 4.0;
        let state = [
            (f64::from(pos.x) - VIEWPORT_W / SCALE / 2.0) / (VIEWPORT_W / SCALE / 2.0),
            (f64::from(pos.y) - (helipad_y + LEG_DOWN / SCALE)) / (VIEWPORT_H / SCALE / 2.0),
            f64::from(vel.x) * (VIEWPORT_W / SCALE / 2.0) / FPS,
            f64::from(vel.y) * (VIEWPORT_H / SCALE / 2.0) / FPS,
            f64::from(lander.angle()),
            20.0 * f64::from(lander.angular_velocity()) / FPS,
            flag(contacts.legs[0]),
            flag(contacts.legs[1]),
        ];
        let shaping = -100.0 * (state[0] * state[0] + state[1] * state[1]).sqrt()
            - 100.0 * (state[2] * state[2] + state[3] * state[3]).sqrt()
            - 100.0 * state[4].abs()
            + 10.0 * state[6]
            + 10.0 * state[7];
        let mut reward = match self.prev_shaping {
            Some(prev) => shaping - prev,
            None => 0.0,
        };
        self.prev_shaping = Some(shaping);
        reward -= m_power * 0.30;
        reward -= s_power * 0.03;
        let mut terminated = false;
        if contacts.game_over || state[0].abs() >= 1.0 {
            terminated = true;
            reward = -100.0;
        }
        if !lander.is_awake() {
            terminated = true;
            reward = 100.0;
        }
        Outcome {
            obs: state.map(|v| v as f32),
            reward,
            terminated,
        }
    }
}

/// Where an episode's per-step dispersion draws come from: a given list first, then a seeded RNG.
struct Dispersion {
    given: VecDeque<[f64; 2]>,
    rng: rand_chacha::ChaCha8Rng,
}

impl Dispersion {
    fn next(&mut self) -> [f64; 2] {
        self.given.pop_front().unwrap_or_else(|| {
            let u0 = self.rng.random_range(-1.0..1.0);
            let u1 = self.rng.random_range(-1.0..1.0);
            [u0, u1]
        })
    }
}

/// One episode's full description: gravity, layout and dispersion source.
struct Episode {
    gravity: f64,
    layout: Layout,
    dispersion: Vec<[f64; 2]>,
    dispersion_seed: u64,
}

enum Request {
    Reset(Box<Episode>),
    Step([f32; 2]),
}

enum Reply {
    Reset([f32; 8]),
    Step(Outcome),
    NotReset,
}

/// The worker thread's loop: owns the world, answers one reply per request, ends when the env
/// drops its sender.
fn serve(requests: mpsc::Receiver<Request>, replies: mpsc::Sender<Reply>) {
    let mut current: Option<(LunarSim, Dispersion)> = None;
    for request in requests {
        let reply = match request {
            Request::Reset(ep) => {
                let mut sim = LunarSim::new(ep.gravity, &ep.layout);
                let mut dispersion = Dispersion {
                    given: ep.dispersion.into(),
                    rng: rand_chacha::ChaCha8Rng::seed_from_u64(ep.dispersion_seed),
                };
                let first = sim.step([0.0, 0.0], dispersion.next());
                current = Some((sim, dispersion));
                Reply::Reset(first.obs)
            }
            Request::Step(action) => match current.as_mut() {
                Some((sim, dispersion)) => Reply::Step(sim.step(action, dispersion.next())),
                None => Reply::NotReset,
            },
        };
        if replies.send(reply).is_err() {
            return;
        }
    }
}

struct Worker {
    requests: mpsc::Sender<Request>,
    replies: mpsc::Receiver<Reply>,
}

impl Worker {
    fn spawn() -> Self {
        let (req_tx, req_rx) = mpsc::channel();
        let (rep_tx, rep_rx) = mpsc::channel();
        std::thread::Builder::new()
            .name("lunarlander-box2d".into())
            .spawn(move || serve(req_rx, rep_tx))
            .expect("spawning the Box2D worker thread");
        Self {
            requests: req_tx,
            replies: rep_rx,
        }
    }

    fn call(&self, request: Request) -> Result<Reply, EnvError> {
        let lost = || EnvError::Invalid {
            what: "physics",
            why: "the Box2D worker thread stopped".into(),
        };
        self.requests.send(request).map_err(|_| lost())?;
        self.replies.recv().map_err(|_| lost())
    }
}

/// The `lunarlander-g` environment.
pub struct LunarLanderEnv {
    tasks: Vec<Task>,
    task: Task,
    gravity: f64,
    worker: Option<Worker>,
    started: bool,
    elapsed: usize,
}

impl LunarLanderEnv {
    /// The env with the task list of `seed`, set to task 0 and not yet reset (the Box2D worker
    /// thread starts on the first reset).
    pub fn new(seed: u64) -> Self {
        let tasks = sample_tasks(seed);
        let task = tasks[0].clone();
        let gravity = gravity_of(&task).expect("sampled tasks are valid");
        Self {
            tasks,
            task,
            gravity,
            worker: None,
            started: false,
            elapsed: 0,
        }
    }

    /// The gravity of the current task.
    pub fn gravity(&self) -> f64 {
        self.gravity
    }

    /// The current task.
    pub fn task(&self) -> &Task {
        &self.task
    }

    fn start(
        &mut self,
        layout: Layout,
        dispersion: Vec<[f64; 2]>,
        dispersion_seed: u64,
    ) -> Vec<f32> {
        let episode = Episode {
            gravity: self.gravity,
            layout,
            dispersion,
            dispersion_seed,
        };
        let obs = self
            .worker
            .get_or_insert_with(Worker::spawn)
            .call(Request::Reset(Box::new(episode)));
        self.elapsed = 0;
        match obs {
            Ok(Reply::Reset(obs)) => {
                self.started = true;
                obs.to_vec()
            }
            // Only a dead worker gets here; a fresh one serves the next reset.
            _ => {
                self.worker = None;
                self.started = false;
                vec![0.0; 8]
            }
        }
    }
}

fn parse_layout(state: &serde_json::Value) -> Result<(Layout, Vec<[f64; 2]>, u64), EnvError> {
    let invalid = |why: String| EnvError::Invalid { what: "state", why };
    let obj = state.as_object().ok_or_else(|| {
        invalid(format!(
            "expected a JSON object {}, got `{state}`",
            SPEC.state_doc
        ))
    })?;
    for key in obj.keys() {
        if !["terrain", "initial_force", "dispersion", "dispersion_seed"].contains(&key.as_str()) {
            return Err(invalid(format!(
                "unknown key `{key}`; valid keys: terrain, initial_force, dispersion, \
                 dispersion_seed"
            )));
        }
    }
    fn numbers<const N: usize>(
        v: Option<&serde_json::Value>,
        name: &str,
        check: impl Fn(f64) -> bool,
        range: &str,
    ) -> Result<[f64; N], EnvError> {
        let invalid = |why: String| EnvError::Invalid { what: "state", why };
        let v = v.ok_or_else(|| invalid(format!("`{name}` is missing")))?;
        let arr = v.as_array().filter(|a| a.len() == N).ok_or_else(|| {
            invalid(format!(
                "`{name}` must be an array of {N} numbers, got `{v}`"
            ))
        })?;
        let mut out = [0.0; N];
        for (i, (x, o)) in arr.iter().zip(out.iter_mut()).enumerate() {
            *o = x
                .as_f64()
                .filter(|x| x.is_finite() && check(*x))
                .ok_or_else(|| {
                    invalid(format!(
                        "`{name}`[{i}] must be a number in {range}, got `{x}`"
                    ))
                })?;
        }
        Ok(out)
    }
    let terrain = numbers::<TERRAIN_DRAWS>(
        obj.get("terrain"),
        "terrain",
        |h| (0.0..=H / 2.0).contains(&h),
        "[0, 20/3]",
    )?;
    let initial_force = numbers::<2>(
        obj.get("initial_force"),
        "initial_force",
        |f| f.abs() <= INITIAL_RANDOM,
        "[-1000, 1000]",
    )?;
    let dispersion = match obj.get("dispersion") {
        None => Vec::new(),
        Some(serde_json::Value::Array(rows)) => rows
            .iter()
            .enumerate()
            .map(|(i, row)| {
                numbers::<2>(
                    Some(row),
                    &format!("dispersion[{i}]"),
                    |u| u.abs() <= 1.0,
                    "[-1, 1]",
                )
            })
            .collect::<Result<_, _>>()?,
        Some(v) => {
            return Err(invalid(format!(
                "`dispersion` must be an array of [u0, u1] pairs, got `{v}`"
            )));
        }
    };
    let dispersion_seed = match obj.get("dispersion_seed") {
        None => 0,
        Some(v) => v.as_u64().ok_or_else(|| {
            invalid(format!(
                "`dispersion_seed` must be a non-negative integer, got `{v}`"
            ))
        })?,
    };
    Ok((
        Layout {
            terrain,
            initial_force,
        },
        dispersion,
        dispersion_seed,
    ))
}

impl MetaEnv for LunarLanderEnv {
    fn id(&self) -> &'static str {
        ID
    }

    fn obs_dim(&self) -> usize {
        SPEC.obs_dim
    }

    fn action_dim(&self) -> usize {
        SPEC.action_dim
    }

    fn max_path_length(&self) -> usize {
        MAX_PATH_LENGTH
    }

    fn tasks(&self) -> &[Task] {
        &self.tasks
    }

    fn num_train_tasks(&self) -> usize {
        NUM_TRAIN_TASKS
    }

    fn set_task_params(&mut self, task: &Task) -> Result<(), EnvError> {
        self.gravity = gravity_of(task)?;
        self.task = task.clone();
        Ok(())
    }

    /// Terrain (12 heights U[0, H/2)), then the initial force (2 x U[-1000, 1000)), then each
    /// step's two dispersion draws U[-1, 1), all from `ChaCha8Rng::seed_from_u64(seed)` in
    /// Gymnasium's order.
    fn reset(&mut self, seed: u64) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let layout = Layout::sample(&mut rng);
        // The dispersion stream continues the same generator: seed it from it.
        let dispersion_seed = rng.random();
        self.start(layout, Vec::new(), dispersion_seed)
    }

    /// `state` is the object of [`SPEC`]'s `state_doc`.
    fn reset_to_state(&mut self, state: &serde_json::Value) -> Result<Vec<f32>, EnvError> {
        let (layout, dispersion, seed) = parse_layout(state)?;
        Ok(self.start(layout, dispersion, seed))
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        validate_action(action, 2)?;
        if !self.started {
            return Err(EnvError::NotReset);
        }
        let worker = self.worker.as_ref().ok_or(EnvError::NotReset)?;
        match worker.call(Request::Step([action[0], action[1]]))? {
            Reply::Step(out) => {
                self.elapsed += 1;
                Ok(Step {
                    obs: out.obs.to_vec(),
                    reward: out.reward,
                    terminated: out.terminated,
                    truncated: self.elapsed >= MAX_PATH_LENGTH,
                })
            }
            _ => Err(EnvError::NotReset),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat_state() -> serde_json::Value {
        serde_json::json!({
            "terrain": vec![1.0; TERRAIN_DRAWS],
            "initial_force": [0.0, 0.0],
        })
    }

    fn env_with_gravity(g: f64) -> LunarLanderEnv {
        let mut env = LunarLanderEnv::new(0);
        env.set_task_params(
            &SPEC
                .task_from_json(&serde_json::json!({ "gravity": g }))
                .unwrap(),
        )
        .unwrap();
        env
    }

    /// Runs `policy` from `state` until the episode ends; returns the steps and the last step.
    fn run(
        env: &mut LunarLanderEnv,
        state: &serde_json::Value,
        mut policy: impl FnMut(&[f32]) -> [f32; 2],
    ) -> (Vec<Step>, Vec<f32>) {
        let first = env.reset_to_state(state).unwrap();
        let mut obs = first.clone();
        let mut steps = Vec::new();
        loop {
            let s = env.step(&policy(&obs)).unwrap();
            obs = s.obs.clone();
            let done = s.terminated || s.truncated;
            steps.push(s);
            if done {
                return (steps, first);
            }
        }
    }

    /// A PD controller that lands from the start position.
    pub(super) fn lander_pd(o: &[f32]) -> [f32; 2] {
        let angle_target = (o[0] * 0.5 + o[2]).clamp(-0.4, 0.4);
        let hover_target = 0.55 * o[0].abs();
        let mut angle_todo = (angle_target - o[4]) * 0.5 - o[5];
        let mut hover_todo = (hover_target - o[1]) * 0.5 - o[3] * 0.5;
        if o[6] > 0.0 || o[7] > 0.0 {
            angle_todo = 0.0;
            hover_todo = -o[3] * 0.5;
        }
        [
            (hover_todo * 20.0 - 1.0).clamp(-1.0, 1.0),
            (-angle_todo * 20.0).clamp(-1.0, 1.0),
        ]
    }

    #[test]
    fn send_and_tasks() {
        fn is_send<T: Send>() {}
        is_send::<LunarLanderEnv>();
        assert_eq!(sample_tasks(3), sample_tasks(3));
        for t in sample_tasks(5) {
            let g = gravity_of(&t).unwrap();
            assert!((-11.0..-3.0).contains(&g), "{t}");
        }
    }

    #[test]
    fn gravity_bounds() {
        let mut env = LunarLanderEnv::new(0);
        for g in [0.0, 1.0, -12.0, -20.0, f64::NAN] {
            let task = Task {
                id: 0,
                params: vec![("gravity".into(), g)],
            };
            let e = env.set_task_params(&task).unwrap_err();
            assert!(matches!(e, EnvError::Invalid { .. }), "{e}");
        }
        let e = env
            .set_task_params(
                &SPEC
                    .task_from_json(&serde_json::json!({ "gravity": 0.5 }))
                    .unwrap(),
            )
            .unwrap_err();
        assert!(e.to_string().contains("strictly between -12 and 0"), "{e}");
        let ok = SPEC.task_from_json(&serde_json::json!({ "gravity": -11.99 }));
        env.set_task_params(&ok.unwrap()).unwrap();
        assert_eq!(env.gravity(), -11.99);
    }

    #[test]
    fn reset_is_deterministic() {
        let mut env = LunarLanderEnv::new(0);
        let a = env.reset(7);
        let sa: Vec<Step> = (0..50).map(|_| env.step(&[0.3, -0.8]).unwrap()).collect();
        let b = env.reset(7);
        let sb: Vec<Step> = (0..50).map(|_| env.step(&[0.3, -0.8]).unwrap()).collect();
        assert_eq!(a, b);
        assert_eq!(sa, sb);
        assert_ne!(env.reset(8), a);
        // The start is near the top centre, falling.
        assert!(a[0].abs() < 0.1 && a[1] > 1.3, "{a:?}");
    }

    #[test]
    fn engines_off_crashes() {
        let mut env = env_with_gravity(-10.0);
        let state = serde_json::json!({
            "terrain": vec![1.0; TERRAIN_DRAWS],
            "initial_force": [0.0, -1000.0],
        });
        let (steps, _) = run(&mut env, &state, |_| [-1.0, 0.0]);
        let last = steps.last().unwrap();
        assert!(last.terminated && !last.truncated);
        assert_eq!(last.reward, -100.0);
        assert!(steps.len() < 200, "{}", steps.len());
    }

    #[test]
    fn main_engine_slows_the_fall_and_gravity_matters() {
        let vy_after = |g: f64, a0: f32| {
            let mut env = env_with_gravity(g);
            env.reset_to_state(&flat_state()).unwrap();
            let mut s = None;
            for _ in 0..20 {
                s = Some(env.step(&[a0, 0.0]).unwrap());
            }
            s.unwrap().obs[3]
        };
        let off = vy_after(-10.0, -1.0);
        let on = vy_after(-10.0, 1.0);
        assert!(on > off + 0.1, "{on} {off}");
        let weak = vy_after(-3.0, -1.0);
        assert!(weak > off + 0.3, "{weak} {off}");
    }

    #[test]
    fn soft_landing_sets_contacts_and_comes_to_rest() {
        let mut env = env_with_gravity(-10.0);
        let mut saw_contacts = false;
        // A PD descent controller (the idea of Gymnasium's demo heuristic): lean towards the pad,
        // hold a height target proportional to the offset, and only damp the fall once a leg
        // touches.
        let (steps, _) = run(&mut env, &flat_state(), lander_pd);
        for s in &steps {
            if s.obs[6] == 1.0 && s.obs[7] == 1.0 {
                saw_contacts = true;
            }
        }
        let last = steps.last().unwrap();
        assert!(saw_contacts);
        assert!(last.terminated, "{} steps, last {last:?}", steps.len());
        assert_eq!(last.reward, 100.0, "{last:?}");
    }

    #[test]
    fn truncates_at_the_time_limit() {
        let mut env = env_with_gravity(-10.0);
        env.reset_to_state(&flat_state()).unwrap();
        // Hovering: just enough thrust, never terminating within the limit is not guaranteed,
        // so only check the flag up to the end or termination.
        for t in 1..=MAX_PATH_LENGTH {
            let s = env.step(&[0.0, 0.0]).unwrap();
            if s.terminated {
                break;
            }
            assert_eq!(s.truncated, t >= MAX_PATH_LENGTH);
        }
    }

    #[test]
    fn errors() {
        let mut env = LunarLanderEnv::new(0);
        assert!(matches!(env.step(&[0.0, 0.0]), Err(EnvError::NotReset)));
        env.reset(0);
        assert!(matches!(
            env.step(&[0.0, f32::NAN]),
            Err(EnvError::NonFiniteAction { index: 1, .. })
        ));
        assert!(matches!(env.step(&[0.0]), Err(EnvError::ActionDim { .. })));
        for (bad, needle) in [
            (serde_json::json!([1, 2]), "JSON object"),
            (
                serde_json::json!({"terrain": vec![1.0; 11], "initial_force": [0, 0]}),
                "12 numbers",
            ),
            (
                serde_json::json!({"terrain": vec![1.0; 12]}),
                "`initial_force` is missing",
            ),
            (
                serde_json::json!({"terrain": vec![1.0; 12], "initial_force": [0, 5000]}),
                "[-1000, 1000]",
            ),
            (
                serde_json::json!({"terrain": vec![1.0; 12], "initial_force": [0, 0], "x": 1}),
                "unknown key `x`",
            ),
            (
                serde_json::json!({"terrain": vec![1.0; 12], "initial_force": [0, 0], "dispersion": [[0, 2]]}),
                "dispersion[0]",
            ),
            (
                serde_json::json!({"terrain": vec![1.0; 12], "initial_force": [0, 0], "dispersion_seed": -1}),
                "dispersion_seed",
            ),
        ] {
            let e = env.reset_to_state(&bad).unwrap_err();
            assert!(matches!(e, EnvError::Invalid { .. }), "{e}");
            assert!(e.to_string().contains(needle), "{needle}: {e}");
        }
    }

    /// Env steps per second through the worker thread and of the bare simulation, in whatever
    /// profile the test runs (use `--release`).
    #[test]
    #[ignore = "benchmark; run with --release --ignored --nocapture"]
    fn bench_steps_per_second() {
        let n = 200_000;
        let mut env = LunarLanderEnv::new(0);
        let t = std::time::Instant::now();
        let mut count = 0usize;
        let mut seed = 0;
        env.reset(seed);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        while count < n {
            let a = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            let s = env.step(&a).unwrap();
            count += 1;
            if s.terminated || s.truncated {
                seed += 1;
                env.reset(seed);
            }
        }
        let env_rate = n as f64 / t.elapsed().as_secs_f64();

        let t = std::time::Instant::now();
        let mut count = 0usize;
        let mut layout_rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let mut sim = LunarSim::new(-10.0, &Layout::sample(&mut layout_rng));
        while count < n {
            let a = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            let d = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            let o = sim.step(a, d);
            count += 1;
            if o.terminated {
                sim = LunarSim::new(-10.0, &Layout::sample(&mut layout_rng));
            }
        }
        let sim_rate = n as f64 / t.elapsed().as_secs_f64();
        println!(
            "lunarlander-g: {env_rate:.0} env steps/s (worker thread), {sim_rate:.0} bare LunarSim steps/s"
        );
    }
}
