//! The math core: model, topology, estimation, control law, strategies, attack schedules,
//! noise, and the platoon's control step with its V2V delivery. Pure Rust, no IPC and no
//! clock: the offline simulator, the emulator's processes and the analysis all run these same
//! functions.

pub mod attack;
pub mod controller;
pub mod divergence;
pub mod estimation;
pub mod exposure;
pub mod follower;
pub mod metrics;
pub mod model;
pub mod network;
pub mod noise;
pub mod plant;
pub mod rng;
pub mod rules;
pub mod scenario;
pub mod step;
pub mod topology;

pub use attack::{
    gate_forwards, AttackStats, DosSchedule, DosTargets, DosWindow, PacketLoss, PeriodicSpec,
    RandomSpec, WindowOrigin, WindowSpan,
};
pub use controller::Controller;
pub use divergence::Divergence;
pub use estimation::V2vMessage;
pub use follower::{Follower, FollowerOutput, SensorReading};
pub use metrics::{FollowerRow, RunMetrics, Trajectory};
pub use network::{
    dos_like, realised_tallies, AttackGate, AttackRule, GilbertElliott, RuleAction, RuleKind,
    RuleTally,
};
pub use plant::Plant;
pub use scenario::{OnCollision, Scenario, Strategy, Timing};
pub use step::{AttackExposure, DosGate, Gate, Link, Network, Platoon};
pub use topology::{Topology, TopologyKind};
