//! What lwr-sim shows of its world to viewers (`robot/world`, [`reblend_ipc::WorldView`]):
//! the table, the true reaching target, the cups and where the corn is, about 50 times a
//! second, after the cycle's measurement has left (a viewer never delays the robot).

use reblend_ipc::{self as ipc, Open, ServiceNames, WorldKind, WorldView};

use crate::host::WorldHost;
use crate::tasks::{pour, reach};

/// The world service's publisher.
pub struct WorldPublisher {
    _node: ipc::IoxNode,
    publisher: iceoryx2::port::publisher::Publisher<ipc::Iox, WorldView, ()>,
    /// Cycles between snapshots.
    every: u64,
    /// Snapshots that could not be sent.
    pub errors: u64,
}

impl WorldPublisher {
    /// The publisher of `instance`'s world, a snapshot every `every` cycles; `None` (and
    /// why, on stderr) if the service cannot be made.
    pub fn open(instance: &str, every: u64) -> Option<Self> {
        let open = || -> Result<Self, String> {
            let node = ipc::node(&format!("lwr-sim-world-{instance}-{}", std::process::id()))?;
            let service = ipc::world_service(&node, &ServiceNames::new(instance), Open::OrCreate)?;
            let publisher = service.publisher_builder().create().map_err(|e| format!("world publisher: {e:?}"))?;
            Ok(Self { _node: node, publisher, every: every.max(1), errors: 0 })
        };
        open().map_err(|e| eprintln!("lwr-sim: no world service for viewers ({e}); the robot runs without it")).ok()
    }

    /// At cycle `cycle`, every `every` cycles: the snapshot of `world`.
    pub fn cycle(&mut self, cycle: u64, world: Option<&WorldHost>) {
        if !cycle.is_multiple_of(self.every) {
            return;
        }
        let view = snapshot(cycle, world);
        if self.publisher.send_copy(view).is_err() {
            self.errors += 1;
        }
    }
}

/// The table: 1.0 × 1.2 m in front of the robot (the side its tasks lie on), its top at
/// the base's height, where cup B stands (the reaching targets are 0.2 m above it).
fn table(view: &mut WorldView) {
    view.table_center = [-0.75, 0.0, -0.01];
    view.table_size = [1.0, 1.2, 0.02];
}

/// One snapshot.
pub fn snapshot(cycle: u64, world: Option<&WorldHost>) -> WorldView {
    let mut v = WorldView::empty();
    v.cycle = cycle;
    table(&mut v);
    match world {
        None => {}
        Some(WorldHost::Target(t)) => {
            v.kind = WorldKind::ReachTarget as u32;
            v.world_time_s = t.world.time();
            v.target = reach::target(&t.world.q()).to_array();
            v.target_valid = 1;
        }
        Some(WorldHost::Pour(p)) => {
            v.kind = WorldKind::Pour as u32;
            v.world_time_s = p.world.time();
            v.cups_valid = 1;
            // Cup A in the flange's frame (pour::cup_a): its axis the flange's x, its base
            // CUP_A_OFFSET along the flange's z.
            v.cup_a_base = [0.0, 0.0, pour::CUP_A_OFFSET];
            v.cup_a_axis = [1.0, 0.0, 0.0];
            (v.cup_a_radius, v.cup_a_height) = (pour::CUP_A_RADIUS, pour::CUP_A_HEIGHT);
            v.cup_b_base = pour::cup_b_position(p.world.cup_b_x()).to_array();
            (v.cup_b_radius, v.cup_b_height) = (pour::CUP_B_RADIUS, pour::CUP_B_HEIGHT);
            let m = p.world.masses();
            (v.left_kg, v.caught_kg, v.spilled_kg) = (m.left, m.caught, m.spilled);
            v.balance_kg = p.world.balance_rounded();
        }
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pouring_worlds_snapshot_has_its_cups_where_the_world_has_them() {
        let host = WorldHost::Pour(crate::host::PourHost::new(
            &format!("view-unit-{}", std::process::id()),
            1,
            None,
            None,
            None,
        ));
        let v = snapshot(40, Some(&host));
        assert_eq!(v.check(), Ok(WorldKind::Pour));
        let WorldHost::Pour(p) = &host else { unreachable!() };
        assert_eq!(v.cup_b_base, pour::cup_b_position(p.world.cup_b_x()).to_array());
        assert_eq!(v.left_kg, pour::INITIAL_MASS);
        assert_eq!(snapshot(1, None).check(), Ok(WorldKind::None));
    }
}
