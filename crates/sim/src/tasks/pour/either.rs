//! lwr-sim's pouring world, either of the two: the surrogate (`--world pour`, a formula,
//! fast) or the physics world (`--world pour-physics`, kernels of a DEM material), behind one
//! interface.

use super::{Masses, Scene, World, physics};
use reblend_lwr::kinematics::JOINTS;

/// The pouring world lwr-sim hosts.
pub enum PourWorld {
    /// The surrogate ([`World`]).
    Surrogate(World),
    /// The physics world ([`physics::World`]).
    Physics(Box<physics::World>),
}

/// The same call on whichever world it is.
macro_rules! each {
    ($self:expr, $w:ident => $e:expr) => {
        match $self {
            PourWorld::Surrogate($w) => $e,
            PourWorld::Physics($w) => $e,
        }
    };
}

impl PourWorld {
    /// Which: "pour" or "pour-physics" (the `--world` name).
    pub fn name(&self) -> &'static str {
        match self {
            PourWorld::Surrogate(_) => "pour",
            PourWorld::Physics(_) => "pour-physics",
        }
    }

    /// See [`World::set_scene`].
    pub fn set_scene(&mut self, scene: Scene) {
        each!(self, w => w.set_scene(scene))
    }

    /// See [`World::go`].
    pub fn go(&mut self) {
        each!(self, w => w.go())
    }

    /// See [`World::go_numbered`].
    pub fn go_numbered(&mut self, k: u64) {
        each!(self, w => w.go_numbered(k))
    }

    /// See [`World::pours`].
    pub fn pours(&self) -> u64 {
        each!(self, w => w.pours())
    }

    /// See [`World::balance_rounded`].
    pub fn balance_rounded(&self) -> f64 {
        each!(self, w => w.balance_rounded())
    }

    /// See [`World::read_balance`].
    pub fn read_balance(&mut self) -> f64 {
        each!(self, w => w.read_balance())
    }

    /// See [`World::balance_true`].
    pub fn balance_true(&self) -> f64 {
        each!(self, w => w.balance_true())
    }

    /// See [`World::running`].
    pub fn running(&self) -> bool {
        each!(self, w => w.running())
    }

    /// See [`World::scene`].
    pub fn scene(&self) -> &Scene {
        each!(self, w => w.scene())
    }

    /// See [`World::time`].
    pub fn time(&self) -> f64 {
        each!(self, w => w.time())
    }

    /// See [`World::masses`].
    pub fn masses(&self) -> Masses {
        each!(self, w => w.masses())
    }

    /// See [`World::cup_b_x`].
    pub fn cup_b_x(&self) -> f64 {
        each!(self, w => w.cup_b_x())
    }

    /// See [`World::q`].
    pub fn q(&self) -> [f64; 2] {
        each!(self, w => w.q())
    }

    /// Where the arm is while no pour runs: the physics world's next fill goes into cup A
    /// there (the surrogate needs nothing).
    pub fn see(&mut self, q: &[f64; JOINTS]) {
        if let PourWorld::Physics(w) = self {
            w.see(q);
        }
    }

    /// See [`World::step`].
    pub fn step(&mut self, dt: f64, q: &[f64; JOINTS]) {
        each!(self, w => w.step(dt, q))
    }
}
