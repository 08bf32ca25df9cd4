//! How state is saved and restored by name: the networks, the optimisers and the agents above them all hand
//! their tensors and counters to one visitor, so a checkpoint is written and read by the same walk. It lives in
//! `nn`, the bottom layer, because the layers themselves are visited.

use rand_chacha::ChaCha8Rng;

/// Receives every piece of a network's or an agent's state by name: once to save it (read the slices), once to
/// restore it
/// (write into them). Names are stable across runs of the same configuration.
pub trait StateVisitor {
    fn tensor(&mut self, name: &str, data: &mut [f32]);
    fn counter(&mut self, name: &str, value: &mut u64);
}

/// Visits a ChaCha8 generator's full state (seed, stream, word position) as counters and rebuilds it from
/// what the visitor leaves there, so the same call saves and restores it.
pub fn visit_chacha(name: &str, rng: &mut ChaCha8Rng, v: &mut dyn StateVisitor) {
    use rand::SeedableRng;
    let seed = rng.get_seed();
    let mut words: [u64; 4] =
        std::array::from_fn(|i| u64::from_le_bytes(seed[8 * i..8 * i + 8].try_into().unwrap()));
    for (i, w) in words.iter_mut().enumerate() {
        v.counter(&format!("{name}.seed{i}"), w);
    }
    let mut stream = rng.get_stream();
    v.counter(&format!("{name}.stream"), &mut stream);
    let pos = rng.get_word_pos();
    let (mut lo, mut hi) = (pos as u64, (pos >> 64) as u64);
    v.counter(&format!("{name}.word_pos_lo"), &mut lo);
    v.counter(&format!("{name}.word_pos_hi"), &mut hi);
    let mut bytes = [0u8; 32];
    for (i, w) in words.iter().enumerate() {
        bytes[8 * i..8 * i + 8].copy_from_slice(&w.to_le_bytes());
    }
    *rng = ChaCha8Rng::from_seed(bytes);
    rng.set_stream(stream);
    rng.set_word_pos(u128::from(lo) | (u128::from(hi) << 64));
}
