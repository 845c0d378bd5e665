use platoon_emu::analysis::modes;
use platoon_emu::config::load_scenario;
use std::path::Path;

#[test]
fn scratch_modes_vs_speed() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
    let base = load_scenario(&path).unwrap();
    let mut a = base.clone();
    a.taus.truncate(2);
    a.initial_positions = vec![-10.0, -20.0];
    a.initial_speeds = vec![15.0; 2];
    a.topology = platoon_emu::core::Topology::preset(a.topology_kind, 2).unwrap();
    let mut b = a.clone();
    b.leader_speed = 25.0;
    b.initial_speeds = vec![25.0; 2];
    let ra = modes::reduce(&modes::extract(&a).unwrap()).unwrap();
    let rb = modes::reduce(&modes::extract(&b).unwrap()).unwrap();
    println!("dims {} {}", ra.dim(), rb.dim());
    println!("normal diff {:e} attacked diff {:e} basis diff {:e}", (&ra.normal - &rb.normal).amax(), (&ra.attacked - &rb.attacked).amax(), (&ra.basis - &rb.basis).amax());
}
