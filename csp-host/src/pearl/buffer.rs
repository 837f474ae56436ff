//! Per-task replay buffers (docs/design.md section 10): fixed capacity, ring overwrite, uniform
//! minibatches with replacement.

use crate::nn::rng::Rng;
use rand::Rng as _;

/// One transition.
#[derive(Clone, Debug, PartialEq)]
pub struct Transition {
    /// Observation before the step.
    pub obs: Vec<f32>,
    /// Action taken, in `[-1, 1]^A`.
    pub action: Vec<f32>,
    /// Reward in the env's own scale.
    pub reward: f32,
    /// Observation after the step.
    pub next_obs: Vec<f32>,
    /// Whether the step ended in a terminal state (not a time-limit cut).
    pub terminal: bool,
}

/// A ring buffer of transitions of one task, stored column-wise.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReplayBuffer {
    obs_dim: usize,
    action_dim: usize,
    capacity: usize,
    /// Next write position.
    top: usize,
    /// Number of valid transitions.
    len: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    terminals: Vec<f32>,
}

/// A minibatch, row-major, `rows` transitions.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    /// Number of transitions.
    pub rows: usize,
    /// `[rows, obs_dim]`.
    pub obs: Vec<f32>,
    /// `[rows, action_dim]`.
    pub actions: Vec<f32>,
    /// `[rows]`.
    pub rewards: Vec<f32>,
    /// `[rows, obs_dim]`.
    pub next_obs: Vec<f32>,
    /// `[rows]`, 1 for terminal.
    pub terminals: Vec<f32>,
}

impl Batch {
    /// Appends one transition.
    pub fn push(&mut self, t: &Transition) {
        self.rows += 1;
        self.obs.extend_from_slice(&t.obs);
        self.actions.extend_from_slice(&t.action);
        self.rewards.push(t.reward);
        self.next_obs.extend_from_slice(&t.next_obs);
        self.terminals.push(if t.terminal { 1.0 } else { 0.0 });
    }

    /// Appends another batch (same dimensions).
    pub fn extend(&mut self, other: &Batch) {
        self.rows += other.rows;
        self.obs.extend_from_slice(&other.obs);
        self.actions.extend_from_slice(&other.actions);
        self.rewards.extend_from_slice(&other.rewards);
        self.next_obs.extend_from_slice(&other.next_obs);
        self.terminals.extend_from_slice(&other.terminals);
    }

    /// The encoder's input rows `[s, a, r]` or `[s, a, r, s']`.
    pub fn context_rows(&self, use_next_obs: bool) -> Vec<f32> {
        let n = self.obs.len() / self.rows.max(1);
        let a = self.actions.len() / self.rows.max(1);
        let mut out = Vec::with_capacity(self.rows * (2 * n + a + 1));
        for i in 0..self.rows {
            out.extend_from_slice(&self.obs[i * n..(i + 1) * n]);
            out.extend_from_slice(&self.actions[i * a..(i + 1) * a]);
            out.push(self.rewards[i]);
            if use_next_obs {
                out.extend_from_slice(&self.next_obs[i * n..(i + 1) * n]);
            }
        }
        out
    }
}

impl ReplayBuffer {
    /// An empty buffer holding at most `capacity` transitions.
    pub fn new(obs_dim: usize, action_dim: usize, capacity: usize) -> Self {
        assert!(capacity > 0, "a replay buffer needs a positive capacity");
        Self {
            obs_dim,
            action_dim,
            capacity,
            top: 0,
            len: 0,
            obs: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            next_obs: Vec::new(),
            terminals: Vec::new(),
        }
    }

    /// Number of stored transitions.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the buffer is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Capacity.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Removes all transitions (PEARL clears a task's encoder buffer before fresh prior data).
    pub fn clear(&mut self) {
        self.top = 0;
        self.len = 0;
        self.obs.clear();
        self.actions.clear();
        self.rewards.clear();
        self.next_obs.clear();
        self.terminals.clear();
    }

    /// Adds one transition, overwriting the oldest once full.
    ///
    /// # Panics
    /// If the dimensions do not match.
    pub fn add(&mut self, t: &Transition) {
        assert_eq!(t.obs.len(), self.obs_dim, "observation size");
        assert_eq!(t.next_obs.len(), self.obs_dim, "next observation size");
        assert_eq!(t.action.len(), self.action_dim, "action size");
        let term = if t.terminal { 1.0 } else { 0.0 };
        if self.len < self.capacity {
            // Storage grows until the capacity is reached; then the ring overwrites.
            self.obs.extend_from_slice(&t.obs);
            self.actions.extend_from_slice(&t.action);
            self.rewards.push(t.reward);
            self.next_obs.extend_from_slice(&t.next_obs);
            self.terminals.push(term);
            self.len += 1;
        } else {
            let i = self.top;
            let (n, a) = (self.obs_dim, self.action_dim);
            self.obs[i * n..(i + 1) * n].copy_from_slice(&t.obs);
            self.actions[i * a..(i + 1) * a].copy_from_slice(&t.action);
            self.rewards[i] = t.reward;
            self.next_obs[i * n..(i + 1) * n].copy_from_slice(&t.next_obs);
            self.terminals[i] = term;
        }
        self.top = (self.top + 1) % self.capacity;
    }

    /// `rows` transitions drawn uniformly with replacement.
    ///
    /// # Panics
    /// If the buffer is empty.
    pub fn sample(&self, rows: usize, rng: &mut Rng) -> Batch {
        assert!(self.len > 0, "sampling from an empty replay buffer");
        let idx: Vec<usize> = (0..rows).map(|_| rng.random_range(0..self.len)).collect();
        self.gather(&idx)
    }

    /// The transitions at `idx` (positions in storage order).
    pub fn gather(&self, idx: &[usize]) -> Batch {
        let (n, a) = (self.obs_dim, self.action_dim);
        let mut b = Batch {
            rows: idx.len(),
            obs: Vec::with_capacity(idx.len() * n),
            actions: Vec::with_capacity(idx.len() * a),
            rewards: Vec::with_capacity(idx.len()),
            next_obs: Vec::with_capacity(idx.len() * n),
            terminals: Vec::with_capacity(idx.len()),
        };
        for &i in idx {
            b.obs.extend_from_slice(&self.obs[i * n..(i + 1) * n]);
            b.actions
                .extend_from_slice(&self.actions[i * a..(i + 1) * a]);
            b.rewards.push(self.rewards[i]);
            b.next_obs
                .extend_from_slice(&self.next_obs[i * n..(i + 1) * n]);
            b.terminals.push(self.terminals[i]);
        }
        b
    }
}

/// One [`ReplayBuffer`] per task.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MultiTaskBuffer {
    /// The buffers, indexed by task.
    pub tasks: Vec<ReplayBuffer>,
}

impl MultiTaskBuffer {
    /// `num_tasks` empty buffers.
    pub fn new(num_tasks: usize, obs_dim: usize, action_dim: usize, capacity: usize) -> Self {
        Self {
            tasks: (0..num_tasks)
                .map(|_| ReplayBuffer::new(obs_dim, action_dim, capacity))
                .collect(),
        }
    }

    /// Adds a transition to task `task`.
    pub fn add(&mut self, task: usize, t: &Transition) {
        self.tasks[task].add(t);
    }

    /// `rows` transitions of task `task`.
    pub fn sample(&self, task: usize, rows: usize, rng: &mut Rng) -> Batch {
        self.tasks[task].sample(rows, rng)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::rng::seeded;

    fn tr(v: f32) -> Transition {
        Transition {
            obs: vec![v, v],
            action: vec![v],
            reward: v,
            next_obs: vec![v + 1.0, v + 1.0],
            terminal: v > 2.5,
        }
    }

    #[test]
    fn ring_overwrites_oldest() {
        let mut b = ReplayBuffer::new(2, 1, 3);
        for i in 0..5 {
            b.add(&tr(i as f32));
        }
        assert_eq!(b.len(), 3);
        // Positions 0, 1 were overwritten by 3, 4; position 2 still holds 2.
        let all = b.gather(&[0, 1, 2]);
        assert_eq!(all.rewards, vec![3.0, 4.0, 2.0]);
        assert_eq!(all.terminals, vec![1.0, 1.0, 0.0]);
        assert_eq!(all.obs, vec![3.0, 3.0, 4.0, 4.0, 2.0, 2.0]);
    }

    #[test]
    fn clear_empties() {
        let mut b = ReplayBuffer::new(2, 1, 10);
        b.add(&tr(1.0));
        b.clear();
        assert!(b.is_empty());
        b.add(&tr(7.0));
        assert_eq!(b.gather(&[0]).rewards, vec![7.0]);
    }

    #[test]
    fn sampling_is_uniform_with_replacement_and_seeded() {
        let mut b = ReplayBuffer::new(2, 1, 100);
        for i in 0..4 {
            b.add(&tr(i as f32));
        }
        let s1 = b.sample(4000, &mut seeded(1, 0));
        let s2 = b.sample(4000, &mut seeded(1, 0));
        assert_eq!(s1, s2);
        let mut counts = [0usize; 4];
        for r in &s1.rewards {
            counts[*r as usize] += 1;
        }
        for c in counts {
            assert!((850..1150).contains(&c), "counts {counts:?}");
        }
    }

    #[test]
    fn context_rows_layout() {
        let mut b = ReplayBuffer::new(2, 1, 10);
        b.add(&tr(1.0));
        let batch = b.gather(&[0]);
        assert_eq!(batch.context_rows(true), vec![1.0, 1.0, 1.0, 1.0, 2.0, 2.0]);
        assert_eq!(batch.context_rows(false), vec![1.0, 1.0, 1.0, 1.0]);
    }
}
