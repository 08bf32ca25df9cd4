//! A trainable tensor with its gradient and its Adam moments, so that an optimiser and a checkpoint can
//! reach everything a parameter carries through one type.

use super::state::StateVisitor;

pub struct Param {
    pub value: Vec<f32>,
    pub grad: Vec<f32>,
    /// Adam's first and second moment estimates.
    pub adam_m: Vec<f32>,
    pub adam_v: Vec<f32>,
}

impl Param {
    pub fn new(value: Vec<f32>) -> Self {
        let n = value.len();
        Self {
            value,
            grad: vec![0.0; n],
            adam_m: vec![0.0; n],
            adam_v: vec![0.0; n],
        }
    }

    pub fn zeros(len: usize) -> Self {
        Self::new(vec![0.0; len])
    }

    pub fn filled(len: usize, v: f32) -> Self {
        Self::new(vec![v; len])
    }

    pub fn len(&self) -> usize {
        self.value.len()
    }

    pub fn is_empty(&self) -> bool {
        self.value.is_empty()
    }

    /// Visits the value and both moments (the gradient is transient and not state).
    pub fn visit(&mut self, name: &str, v: &mut dyn StateVisitor) {
        v.tensor(name, &mut self.value);
        v.tensor(&format!("{name}.adam_m"), &mut self.adam_m);
        v.tensor(&format!("{name}.adam_v"), &mut self.adam_v);
    }
}
