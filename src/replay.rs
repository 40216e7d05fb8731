/// A sampled minibatch in contiguous host buffers.
pub struct Batch {
    pub size: usize,
    pub obs_u8: Vec<u8>, // pixels: size * 9 * H * W, channel-first, oldest frame first (empty for state)
    pub next_obs_u8: Vec<u8>,
    pub obs_f32: Vec<f32>, // state: size * dim (empty for pixels)
    pub next_obs_f32: Vec<f32>,
    pub action: Vec<f32>,   // size * action_dim
    pub reward: Vec<f32>, // size: n-step discounted sum of RAW rewards (the agent applies reward_scale)
    pub discount: Vec<f32>, // size: bootstrap multiplier = gamma^k * product of env discounts (already includes gamma)
}
