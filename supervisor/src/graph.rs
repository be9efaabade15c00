//! Dependency order of the process graph: dependencies start first and stop last.

/// A vertex of the graph: a name, and the names it must start after.
pub trait Dependent {
    /// The vertex's name.
    fn name(&self) -> &str;
    /// The names it depends on.
    fn depends_on(&self) -> &[String];
}

/// Why the graph has no valid order.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum GraphError {
    /// A `depends_on` entry names no process.
    #[error("process `{process}`: `depends_on` names `{dependency}`, which is not a `[[process]]`")]
    UnknownDependency {
        /// The process with the bad entry.
        process: String,
        /// The missing name.
        dependency: String,
    },
    /// The dependencies loop; the names go round the cycle.
    #[error("`depends_on` forms a cycle: {}", .0.join(" -> "))]
    Cycle(Vec<String>),
}

#[derive(Clone, Copy, PartialEq)]
enum Mark {
    New,
    Visiting,
    Done,
}

/// Indices of `processes` with every process after its dependencies; ties keep file order.
pub fn start_order<T: Dependent>(processes: &[T]) -> Result<Vec<usize>, GraphError> {
    let deps = resolve(processes)?;
    let mut marks = vec![Mark::New; processes.len()];
    let mut order = Vec::with_capacity(processes.len());
    let mut path = Vec::new();
    for i in 0..processes.len() {
        visit(i, &deps, &mut marks, &mut path, &mut order).map_err(|cycle| {
            GraphError::Cycle(
                cycle
                    .iter()
                    .map(|&j| processes[j].name().to_string())
                    .collect(),
            )
        })?;
    }
    Ok(order)
}

/// Each process's dependencies as indices.
fn resolve<T: Dependent>(processes: &[T]) -> Result<Vec<Vec<usize>>, GraphError> {
    processes
        .iter()
        .map(|p| {
            p.depends_on()
                .iter()
                .map(|d| {
                    processes.iter().position(|q| q.name() == d).ok_or_else(|| {
                        GraphError::UnknownDependency {
                            process: p.name().to_string(),
                            dependency: d.clone(),
                        }
                    })
                })
                .collect()
        })
        .collect()
}

/// Depth-first post-order; on a back edge returns the cycle, closed (first == last).
fn visit(
    i: usize,
    deps: &[Vec<usize>],
    marks: &mut [Mark],
    path: &mut Vec<usize>,
    order: &mut Vec<usize>,
) -> Result<(), Vec<usize>> {
    match marks[i] {
        Mark::Done => return Ok(()),
        Mark::Visiting => {
            let start = path.iter().position(|&j| j == i).unwrap_or(0);
            let mut cycle = path[start..].to_vec();
            cycle.push(i);
            return Err(cycle);
        }
        Mark::New => {}
    }
    marks[i] = Mark::Visiting;
    path.push(i);
    for &d in &deps[i] {
        visit(d, deps, marks, path, order)?;
    }
    path.pop();
    marks[i] = Mark::Done;
    order.push(i);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Vertex {
        name: String,
        deps: Vec<String>,
    }

    impl Dependent for Vertex {
        fn name(&self) -> &str {
            &self.name
        }
        fn depends_on(&self) -> &[String] {
            &self.deps
        }
    }

    fn order(edges: &[(&str, &[&str])]) -> Result<Vec<String>, GraphError> {
        let graph: Vec<Vertex> = edges
            .iter()
            .map(|(name, deps)| Vertex {
                name: name.to_string(),
                deps: deps.iter().map(|d| d.to_string()).collect(),
            })
            .collect();
        Ok(start_order(&graph)?
            .iter()
            .map(|&i| graph[i].name.clone())
            .collect())
    }
    #[test]
    fn dependencies_come_first() {
        let o = order(&[
            ("perception", &["camera"]),
            ("camera", &["control"]),
            ("control", &[]),
        ])
        .unwrap();
        assert_eq!(o, ["control", "camera", "perception"]);
    }

    #[test]
    fn independent_processes_keep_file_order() {
        let o = order(&[("b", &[]), ("a", &[]), ("c", &["a", "b"])]).unwrap();
        assert_eq!(o, ["b", "a", "c"]);
    }

    #[test]
    fn cycle_is_reported_with_its_path() {
        let e = order(&[("a", &["c"]), ("b", &["a"]), ("c", &["b"]), ("d", &[])])
            .unwrap_err()
            .to_string();
        assert!(e.contains("a -> c -> b -> a"), "{e}");
    }

    #[test]
    fn self_dependency_is_a_cycle() {
        let e = order(&[("a", &["a"])]).unwrap_err().to_string();
        assert!(e.contains("a -> a"), "{e}");
    }
}
