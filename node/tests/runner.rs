//! The scaffold over real shared memory: a node prepared on a thread while the runner beats
//! `Starting`, run until a `Shutdown` command, with a last `Stopping` beat; commands sent while
//! it prepared reach it once it runs.

use node::task::{Context, Health, Next, Node, Runner};
use shm_types::topics::{Commands, Heartbeats};
use shm_types::{Bus, CommandKind, ProcessState, SupervisorCommand};
use std::time::{Duration, Instant};

#[derive(Default)]
struct Counter {
    steps: u64,
    commands: Vec<CommandKind>,
    stopped: bool,
}

impl Node for Counter {
    fn step(&mut self, _ctx: &Context, _until: Instant) -> anyhow::Result<Next> {
        self.steps += 1;
        Ok(Next::At(Instant::now() + Duration::from_millis(20)))
    }

    fn on_command(&mut self, _ctx: &Context, cmd: &SupervisorCommand) -> anyhow::Result<()> {
        self.commands.push(cmd.kind);
        Ok(())
    }

    fn health(&mut self) -> Health {
        Health::running(50.0, format!("{} steps", self.steps))
    }

    fn stop(&mut self) {
        self.stopped = true;
    }
}

#[test]
fn a_node_prepares_beating_starting_then_runs_until_shutdown() {
    let namespace = format!("node_runner_{}", std::process::id());
    let _purge = shm_types::bus::PurgeOnDrop(namespace.clone());
    let driver = Bus::with_namespace("runner_driver", &namespace, false).unwrap();
    let beats = driver.subscriber::<Heartbeats>().unwrap();
    let commands = driver.publisher::<Commands>().unwrap();
    let _ = beats.receive().unwrap();

    let ns = namespace.clone();
    let node = std::thread::spawn(move || -> anyhow::Result<Counter> {
        let bus = Bus::with_namespace("counter", &ns, false)?;
        let mut runner = Runner::on(bus, "counter")?;
        let prepared = runner.prepare("warming up", || {
            std::thread::sleep(Duration::from_millis(600));
            Ok(Counter::default())
        })?;
        let mut node = prepared.expect("no stop request while preparing");
        runner.run(&mut node)?;
        Ok(node)
    });

    let mut seen: Vec<(ProcessState, String)> = Vec::new();
    let read = |seen: &mut Vec<(ProcessState, String)>| {
        while let Some(hb) = beats.receive().unwrap() {
            if hb.process.as_str() == "counter" {
                seen.push((hb.state, hb.detail.as_str().to_string()));
            }
        }
    };
    let send = |kind| {
        commands
            .send_copy(SupervisorCommand::new("counter", kind))
            .unwrap()
    };
    let deadline = Instant::now() + Duration::from_secs(10);
    while !seen.iter().any(|(s, _)| *s == ProcessState::Starting) {
        assert!(Instant::now() < deadline, "no Starting heartbeat");
        std::thread::sleep(Duration::from_millis(10));
        read(&mut seen);
    }
    // Addressed to the node while it prepares: kept for it.
    send(CommandKind::Halt);
    while !seen.iter().any(|(s, _)| *s == ProcessState::Running) {
        assert!(Instant::now() < deadline, "no Running heartbeat: {seen:?}");
        std::thread::sleep(Duration::from_millis(10));
        read(&mut seen);
    }
    send(CommandKind::ClearGoal);
    std::thread::sleep(Duration::from_millis(200));
    send(CommandKind::Shutdown);
    let node = node.join().unwrap().unwrap();
    read(&mut seen);

    let starting = seen
        .iter()
        .filter(|(s, d)| *s == ProcessState::Starting && d == "warming up")
        .count();
    assert!(starting >= 3, "beats while preparing 600 ms: {seen:?}");
    assert!(
        seen.iter()
            .any(|(s, d)| *s == ProcessState::Running && d.ends_with("steps"))
    );
    assert_eq!(seen.last().unwrap().0, ProcessState::Stopping, "{seen:?}");
    assert_eq!(node.commands, [CommandKind::Halt, CommandKind::ClearGoal]);
    assert!(node.steps > 0 && node.stopped);
}
