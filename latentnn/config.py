"""Typed configs, named presets and validation.

One ``Config`` holds a dataclass per component. A preset is a set of dotted
overrides on the defaults (``paper`` = the paper's appendix sizes); every field
is reachable from the command line as ``--section.field``. The resolved config
is validated before a run starts and saved to the run folder.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from latentnn.errors import LatentnnError


#: the paper's ablation ladder (the default grid of sweeps and benchmarks)
def linear_schedule(start: float, end: float, steps: int, t: int) -> float:
    """``start`` at t = 0, moving linearly to ``end`` at t = ``steps`` and staying there
    (``end`` throughout when ``steps`` <= 0)."""
    frac = min(1.0, t / steps) if steps > 0 else 1.0
    return start + frac * (end - start)


LADDER = ("rad", "rad+is", "rad+is+vc", "full")
#: the ladder and the paper's baselines
METHODS = (*LADDER, "coder", "modem", "dreamerv2")
# p_d per task (paper appendix, Table "p_d"); tasks not listed use 0.15
DEMO_FRACTION = {
    "lift": 0.15,
    "door": 0.15,
    "stack": 0.15,
    "move_can": 0.2,
    "pointmaze": 0.15,
    "pointmaze_medium": 0.15,
    "pointmaze_large": 0.15,
}


@dataclass
class EnvConfig:
    task: str = "lift"
    """Task name: lift, door, stack, move_can, pointmaze (U-maze), pointmaze_medium,
    pointmaze_large, fake, or robot (a robot server: see the robot section)."""
    image_size: int = 128
    """Rendered image side in pixels (observation is uint8 [6, S, S])."""
    crop_size: int = 112
    """Side of the random crop (training) / centre crop (acting)."""
    max_steps: int = 0
    """Episode length before truncation; 0 = the task's default (paper appendix)."""
    r_done: float = 100.0
    """Reward on the step that reaches the goal (the episode then terminates)."""
    r_live: float = -1.0
    """Reward on every other step."""
    fast_render: bool = True
    """Turn shadows and reflections off (robosuite); ~40% faster rendering on CPU."""
    min_step_s: float = 0.0
    """Every step of a simulated task lasts at least this long (the rest is slept): a real
    robot's step time (the paper's ~0.5 s) rehearsed in simulation, e.g. to compare with
    a run through ``latentnn robot-server --fault-latency-s``. 0 = as fast as it runs."""
    fixed_length: bool = False
    """Fixed-length episodes: success does not end an episode (it runs max_steps steps,
    r_done on each step in the goal) and the episode counts as a success if any step
    was (MoDem's and DreamerV2's protocol in the paper)."""


@dataclass
class RobotConfig:
    """Task ``robot``: a robot server reached over the network (``latentnn.robot``)."""

    address: str = "tcp://127.0.0.1:5555"
    """The robot server (``latentnn robot-server`` or ``latentnn ros-bridge``)."""
    sim_task: str = ""
    """The robosuite task the server simulates (its ``--sim``); empty for a real robot."""
    box: str = ""
    """Workspace box 'x0,y0,z0,x1,y1,z1' for the end effector, metres, base frame;
    empty = the simulator's (safety.SIM_LIMITS) or the real default (x 0.3..0.8,
    y -0.5..0.5, z 0..0.5). The server must use the same (the config hash)."""
    max_step_m: float = 0.0
    """Largest position change per step and axis, m; 0 = 0.05."""
    max_step_rad: float = 0.0
    """Largest orientation change per step, rad; 0 = 0.9 (sim) or pi/10 (real)."""
    pos_gain: float = 0.05
    """Metres of end-effector motion per action unit and axis (the simulator's 0.05)."""
    rot_gain: float = 0.0
    """Radians per action unit and rotation axis; 0 = 0.5 (sim, as robosuite) or 0.1 (real)."""
    ttl_s: float = 1.0
    """A move is valid this long; the server holds the pose when no newer one arrives."""
    timeout_s: float = 2.0
    """Deadline of a reply to a move or state request, s (above the arm's step time)."""
    reset_timeout_s: float = 30.0
    """Deadline of a reset (a real arm drives home), s."""
    connect_timeout_s: float = 10.0
    """Total time to open a session (hello, with backoff), s."""
    recover_timeout_s: float = 10.0
    """Time to recover from a fault (reconnect, recover, roll back) before the episode
    ends as truncated, s."""
    success: str = "server"
    """'server' (the simulator's success check) or a pixel detector preset
    (latentnn.robot.detectors: blue_patch, red_block)."""
    stiffness: str = ""
    """'N/m,Nm/rad' Cartesian stiffness sent on connect; empty = keep the server's."""


@dataclass
class CoderConfig:
    """Method ``coder``: contrastive encoder pre-training and auxiliary loss (CURL-style)."""

    pretrain_updates: int = 1000
    """InfoNCE updates on the demonstrations before RL (ours: ~40 s at the cpu preset)."""
    aux_every: int = 1
    """One contrastive update after every ``aux_every`` SAC updates (0 = none). A separate
    Adam as in CURL, so a loss weight would be cancelled by Adam's normalisation: the
    schedule (and ``lr``) set how much it moves the encoder."""
    lr: float = 1e-3
    """Adam learning rate of the contrastive updates (encoder and W)."""
    batch_size: int = 128
    """Demo observations per pre-training update (the negatives are the others)."""
    key_tau: float = 0.05
    """EMA rate of the key encoder during pre-training (CURL's encoder tau)."""


@dataclass
class ModemConfig:
    """Method ``modem``: TD-MPC with MoDem's three phases (``latentnn/agent/modem.py``).

    Defaults are MoDem's (its released config, Meta-World suite, where one was given);
    ``cpu`` preset sizes are ours."""

    latent_dim: int = 50
    """Dimension of the world model's latent state z."""
    mlp_dim: int = 512
    """Width of the dynamics, reward, value and policy MLPs."""
    encoder_channels: int = 32
    """Conv channels of the image encoder (our RL encoder's layers, Linear to z)."""
    horizon: int = 5
    """Steps of a training sequence and the longest planning horizon."""
    horizon_ramp_steps: int = 25_000
    """The planning horizon grows linearly from 1 to ``horizon`` over these env steps."""
    iterations: int = 4
    """MPPI iterations per planning call (Meta-World: 4; DMControl: 6; Adroit: 8)."""
    num_samples: int = 512
    """Action sequences sampled from the planner's Gaussian per iteration."""
    num_elites: int = 64
    """Best sequences that refit the Gaussian."""
    mixture_coef: float = 0.05
    """Fraction of extra sequences rolled out by the policy prior (0.05 x 512 = 25)."""
    temperature: float = 0.5
    """Softmax temperature of the elites' value weights."""
    momentum: float = 0.1
    """Weight of the previous mean when the Gaussian is refit."""
    min_std: float = 0.05
    """Floor of the planner's std and the policy prior's noise."""
    std_start: float = 0.1
    """Planner std floor at the start of interaction; decays linearly to ``min_std``."""
    std_decay_steps: int = 12_500
    """Env steps over which the std floor decays."""
    lr: float = 3e-4
    """Adam learning rate (world model, policy prior, BC)."""
    batch_size: int = 256
    """Sequences per update (sets replay.batch_size for this method)."""
    consistency_coef: float = 2.0
    """Weight of the latent-consistency loss."""
    reward_coef: float = 0.5
    """Weight of the reward-prediction loss."""
    value_coef: float = 0.1
    """Weight of the TD loss."""
    rho: float = 0.5
    """Per-step decay of the loss weights along a sequence."""
    grad_clip: float = 10.0
    """Gradient-norm clip."""
    tau: float = 0.01
    """Polyak rate of the target network, updated every 2nd update."""
    reward_scale: float = 0.01
    """Rewards are multiplied by this in the world model (r_done 100 -> 1, MoDem's
    success-reward scale), so the MPPI temperature keeps its meaning."""
    frame_stack: int = 2
    """Frames the encoder sees, newest last (MoDem's 2: 12 channels for our two cameras;
    a single frame shows no velocity). 1 = the current frame only (this project's modem
    runs before 2026-12-16)."""
    plan_used_actions: bool = True
    """Model, plan and act only in the action dims the task uses (PointMaze and fake: the
    first 2 of 7; the others are held at 0), as MoDem would on a task with that action
    space. false = all 7 (this project's modem runs before 2026-12-16: the planner then
    searched 5 dims the task ignores and the world model extrapolated over them)."""
    bc_updates: int = 0
    """Phase 1: behaviour-cloning updates of encoder + policy prior on the demos;
    0 = MoDem's 2 x (demo steps)."""
    seed_steps: int = 5000
    """Phase 2: env steps acted by the BC prior (no planning, no updates); then as many
    world-model updates at once (sets train.update_after and train.update_burst)."""
    demo_start: float = 0.5
    """Phase 3: fraction of each batch drawn from the demos, at the start of interaction
    (Meta-World: 0.5; DMControl and Adroit: 0.75) ..."""
    demo_end: float = 0.25
    """... decaying linearly to this ..."""
    demo_decay_steps: int = 50_000
    """... over these env steps (sets replay.demo_fraction and its schedule)."""


@dataclass
class DreamerConfig:
    """Method ``dreamerv2``: an RSSM world model with discrete latents and an actor-critic
    learned in imagination (``latentnn/agent/dreamer.py``). Defaults are DreamerV2's
    continuous-control (DMC) settings; ``cpu`` preset sizes are ours."""

    deter_dim: int = 200
    """GRU (deterministic) state size."""
    stoch_dim: int = 32
    """Categorical latent variables per state ..."""
    classes: int = 32
    """... each with this many classes."""
    hidden_dim: int = 200
    """Width of the RSSM's MLPs."""
    mlp_dim: int = 400
    """Width of the reward, continue, actor and critic MLPs (4 hidden layers)."""
    cnn_depth: int = 48
    """Channels of the first encoder conv (doubling per layer; the decoder mirrors it)."""
    seq_len: int = 50
    """Steps per training sequence."""
    act_used_actions: bool = True
    """The world model and the actor see and choose only the action dims the task uses
    (PointMaze and fake: the first 2 of 7; the others are acted as 0). false = all 7
    (this project's dreamerv2 runs before 2026-12-16)."""
    batch_size: int = 16
    """Sequences per update (sets replay.batch_size for this method)."""
    train_every: int = 5
    """One update every this many env steps (sets train.updates_per_step = 1 / this)."""
    model_lr: float = 3e-4
    """Adam learning rate of the world model."""
    actor_lr: float = 8e-5
    """Adam learning rate of the actor."""
    critic_lr: float = 8e-5
    """Adam learning rate of the critic."""
    grad_clip: float = 100.0
    """Gradient-norm clip of each optimiser."""
    kl_balance: float = 0.8
    """KL balancing: weight of the prior's side (the posterior's side gets 1 - this)."""
    kl_free: float = 1.0
    """Free nats: KL below this is not penalised."""
    kl_scale: float = 1.0
    """Weight of the KL loss."""
    imag_horizon: int = 15
    """Imagination steps for the actor-critic."""
    lam: float = 0.95
    """lambda of the lambda-returns."""
    entropy_scale: float = 1e-4
    """Weight of the actor's entropy bonus."""
    actor_dist: str = "trunc_normal"
    """The actor's distribution: ``trunc_normal`` (DreamerV2's for continuous actions)
    or ``tanh_normal`` (DreamerV1's tanh-squashed Gaussian, std 5 at the start: nearly
    bang-bang actions; this project's dreamerv2 runs before 2026-12-17)."""
    target_every: int = 100
    """Copy the critic into its target every this many updates."""
    reward_scale: float = 0.01
    """Rewards are multiplied by this in the world model (r_done 100 -> 1)."""


@dataclass
class AgentConfig:
    encoder_channels: int = 32
    """Conv channels of the RL encoder (4 layers, 3x3, stride 2, LayerNorm + ReLU)."""
    encoder_strides: str = "2,2,2,2"
    """Stride of each RL-encoder conv layer (paper: four stride-2 layers at crop 112)."""
    feature_dim: int = 32
    """RL encoder output (Linear + LayerNorm)."""
    feature_tanh: bool = True
    """tanh after the encoder's LayerNorm, bounding the features (as in RAD and DrQ-v2)."""
    act_used_actions: bool = True
    """The actor and critic see and choose only the action dims the task uses (PointMaze
    and fake: the first 2 of 7, as D4RL's maze2d has; the others are acted as 0), and the
    entropy target is minus that count. false = all 7 with target -7 (this project's SAC
    runs before 2026-12-18). On the medium maze (2-3 seeds) neither measured better
    (benchmarks/results/maze_n_step_actions_2026-12-18/); on by default as the paper's env."""
    target_encoder: bool = True
    """Compute TD targets with a Polyak-averaged copy of the encoder (RAD); False reuses
    the online encoder (DrQ-v2). Same cost per update: o' is encoded once either way."""
    encoder_tau: float = 0.05
    """Polyak rate of the target encoder."""
    encoder_chunk: int = 0
    """Rows of a batch the encoder processes at a time in an update (the critic loss is
    back-propagated per block, gradients summed: the same step). Small blocks keep the
    conv activations in the CPU cache. 0 = auto: 64 on CPU, the whole batch on a GPU."""
    compile: bool = False
    """Compile the conv encoders with torch.compile (inductor: fuses the norm + ReLU
    passes). Paper-size update 172 vs 209 ms here (benchmarks/results/update_compile.md);
    ~45 s of compiling on first use, cached on disk (TORCHINDUCTOR_CACHE_DIR, default
    ~/.cache/latentnn/inductor) for later runs. Without a C++ compiler: eager, with a note."""
    hidden_dim: int = 1024
    """Width of the two hidden layers of actor and critics."""
    critic_layernorm: bool = False
    """LayerNorm before each hidden ReLU of the Q heads (as in RLPD): bounds how fast Q
    can extrapolate on actions the data does not cover."""
    actor_lr: float = 1e-3
    """Actor learning rate."""
    critic_lr: float = 1e-3
    """Critic (and encoder) learning rate."""
    temperature_lr: float = 1e-4
    """Learning rate of the SAC temperature."""
    init_temperature: float = 0.1
    """Initial SAC temperature alpha."""
    gamma: float = 0.99
    """Discount factor."""
    critic_tau: float = 0.01
    """Polyak rate of the target critic heads."""
    actor_update_every: int = 2
    """Update the actor and temperature every this many critic updates."""
    target_update_every: int = 2
    """Update the target networks every this many critic updates."""
    log_std_min: float = -10.0
    """Lower bound of the actor's log-std."""
    log_std_max: float = 2.0
    """Upper bound of the actor's log-std."""
    mlp_bf16: bool = False
    """With the fast path, also run the actor/critic MLPs' hidden layers in bf16 (for
    1024-wide heads); their output layers stay fp32, so Q keeps fp32 precision."""
    value_clip: bool = False
    """Clip TD targets to [r_live / (1 - gamma), r_done]; set by --method (vc)."""
    eval_average_tau: float = 0.0
    """> 0: evaluations act with Polyak averages of the encoder and the actor, started from
    the networks of the first actor update and moved at this rate at every later one (a
    policy smoothed over the last ~1 / tau actor updates; with
    ``train.eval_average_beside``, only the evaluations beside the run's own); training
    episodes keep the online networks. 0 = off (the paper)."""


@dataclass
class ReplayConfig:
    capacity: int = 100_000
    """Transitions kept (demonstrations are extra and never evicted)."""
    batch_size: int = 128
    """SAC batch size b."""
    demo_fraction: float = -1.0
    """p_d: at least ceil(p_d * b) demo transitions per batch; -1 = task default; set
    to 0 by --method rad."""
    demo_fraction_end: float = -1.0
    """p_d decays linearly from demo_fraction to this over demo_decay_steps env steps;
    -1 = constant p_d (the paper's)."""
    demo_decay_steps: int = 0
    """Env steps of the p_d decay (with demo_fraction_end)."""
    n_step: int = 1
    """n-step TD targets for SAC (DrQ-v2 uses 3): the -1 per step reaches a value n times
    faster. 1 = the paper's. With method full each summed step adds its own exploration
    bonus, discounted as its reward (``StepWindow``)."""

    def demo_fraction_at(self, step: int) -> float:
        """p_d at env step ``step`` (the decay schedule, when one is set)."""
        if self.demo_fraction_end < 0:
            return self.demo_fraction
        return linear_schedule(
            self.demo_fraction, self.demo_fraction_end, self.demo_decay_steps, step
        )


#: dreamer.actor_dist's choices (latentnn/agent/dreamer.py's Actor)
ACTOR_DISTS = ("trunc_normal", "tanh_normal")
#: the clamp of the latent model's posterior log-std (latent/model.py's Encoder)
LOG_STD_MIN, LOG_STD_MAX = -8.0, 4.0


@dataclass
class LatentConfig:
    latent_dim: int = 16
    """Dimension of the latent state z."""
    recipe: str = "paper"
    """How the model is trained: ``paper`` (the paper's text: lr 4e-3, model every
    model_every steps, plateau stop) or ``release`` (the authors' v1.0 code: lr 1e-4,
    strides 2,2,2, no MLP LayerNorm, cov + 0.01 I, retrain every 300 env steps until
    one batch's 0.5 MSE(o) + 0.5 MSE(o') < 0.01 or 5000 updates). A recipe only sets
    fields not given explicitly (``RECIPES`` below)."""
    encoder_channels: int = 32
    """Conv channels of the model encoder (3 conv layers with LayerNorm)."""
    encoder_strides: str = "2,1,1"
    """Stride of each of the 3 model-encoder conv layers (release: 2,2,2)."""
    encoder_layernorm: bool = True
    """LayerNorm after the model encoder's first Linear (keeps its ReLUs alive at lr 4e-3;
    not in the paper's appendix)."""
    encoder_hidden: int = 32
    """Width of the model encoder's MLP."""
    decoder: str = "upsample"
    """Decoder: ``upsample`` (the appendix's MLP + upsampling convs) or ``broadcast`` (a
    spatial-broadcast decoder: z tiled over a grid with coordinate channels, then convs)."""
    decoder_hidden: int = 128
    """Width of the decoder's MLP."""
    decoder_channels: int = 128
    """Channels of the decoder's upsampling convs."""
    dynamics_hidden: int = 512
    """Width of the locally-linear dynamics MLP."""
    lr: float = 4e-3
    """Latent model learning rate."""
    batch_size: int = 128
    """Latent model batch size."""
    dynamics_weight: float = 1.0
    """lambda: weight of KL(predicted z' || encoded z')."""
    next_recon_weight: float = 1.0
    """Weight of recon(o' | z'_hat); 0 together with dynamics_weight 0 gives a plain VAE."""
    decoder_std: float = 1.0
    """Std of the Gaussian decoder p(o|z) on pixels scaled to [0, 1] (1 = unit variance);
    the NLL is sum((x_hat - x)^2) / (2 std^2) per image. <= 0: one learned std."""
    mean_image: bool = False
    """The encoder sees, and the decoder predicts, the difference from the mean training
    image (measured once, before the first update): a small moving object over a static
    scene (the PointMaze ball) is then the whole signal."""
    fg_weight: float = 0.0
    """K > 0: each pixel's squared reconstruction error is weighted by 1 + K x its
    distance from the mean training image (|o - mean| summed over the pixel's 3 colour
    channels): what moves over a static scene (the PointMaze ball, ~0.5% of the pixels)
    counts ~K-fold. The stop rule's MSE stays unweighted (the weighted optimum trades
    background error for foreground, so a ``stop_mse`` rule may then never fire). Images
    whose channel count is not a multiple of 3 get one weight per channel. 0 = off (the
    paper's plain Gaussian likelihood). ``benchmarks/results/latent_levers/README.md``."""
    mean_batchnorm: float = 0.0
    """> 0: BN-VAE, the encoder means pass a BatchNorm (no affine) times this scale
    gamma, which bounds the prior KL below by latent_dim * gamma^2 / 2 (0 = off)."""
    kl_free_nats: float = 0.0
    """Free nats of the prior KL per image: KL(q(z|o) || N(0, I)) below this is not
    penalised (0 = off)."""
    posterior_init_std: float = 0.0
    """> 0: the encoder's posterior std starts at this value (the bias of its log-std
    outputs is set to its log), so early samples z are close to the means and the decoder
    does not learn to treat z as noise before z carries anything (0 = PyTorch's default
    initialisation, std ~1)."""
    kl_warmup: int = 0
    """Ramp the prior KL's weight and the posterior's sampling noise linearly from 0 to 1
    over the model's first this many updates (0 = off): the model starts as a
    deterministic autoencoder."""
    kl_hold: int = 0
    """Hold the prior KL's weight and the sampling noise at exactly 0 for the model's
    first this many updates, before the ``kl_warmup`` ramp (0 = no hold): a deterministic
    autoencoder, whose collapsed state is unstable however little the code varies."""
    cov_noise: float = 0.0
    """Added to the predicted covariance: Sigma' = A Sigma A^T + cov_noise * I (release:
    0.01); keeps the dynamics KL finite when Sigma shrinks."""
    stop_mse: float = 0.0
    """Stop a phase at the first update whose batch has 0.5 MSE(o) + 0.5 MSE(o') (per
    pixel, [0, 1] scale) below this (release: 0.01); 0 = off (held-out plateau rule)."""
    model_every: int = 5000
    """Retrain the model every this many env steps (paper: 5000 sim, 300 real robot)."""
    second_phase_after: int = 0
    """Env steps from the end of the first phase (demo frames only) to the second, the
    first on online frames (0 = model_every). A model that has seen only the demos can
    put every online frame within epsilon of one (Lift, cpu preset, seed 1: online bonus
    rate 1.00 until the second phase at step 1230; with 300 here, until step 513, then
    0.11; benchmarks/results/lift_second_phase_2026-12-18/). The authors' release
    retrains every 300 env steps."""
    max_updates: int = 3000
    """Cap on gradient updates per training phase."""
    min_updates: int = 200
    """Updates before the plateau rule may stop a phase."""
    eval_every: int = 100
    """Held-out loss is measured every this many updates."""
    patience: int = 3
    """Stop after this many held-out evaluations without relative improvement."""
    min_improvement: float = 0.01
    """Relative held-out loss improvement that counts as progress."""
    val_fraction: float = 0.1
    """Fraction of transitions held out for the stopping rule."""
    min_val: int = 256
    """Held out at least this many transitions (but never more than a quarter of them)."""


@dataclass
class ExploreConfig:
    alpha: float = 0.98
    """Discount of the exploration reward per step-to-go of the matched demo state."""
    bonus: float = 1.0
    """r_e: exploration reward at a terminal demo state (|r_e| <= |r_live|)."""
    squared: bool = False
    """Compare squared distances against the mean squared step (authors' release)."""
    match: str = "paper"
    """Nearest-demo matching: ``paper`` (o' centre-cropped, demo states o_0..o_T,
    epsilon = mean consecutive distance over all demo steps, d <= epsilon) or
    ``release`` (the authors' code: o' with the batch's random crop, demo states
    o_1..o_T, epsilon = mean over demos of each demo's mean squared consecutive
    distance, d^2 < epsilon; implies squared distances)."""
    cache_latents: bool = True
    """Cache o' latents per replay slot, re-encoding only after a model update or an
    overwrite (benchmarks/results/explore_cost.md); False = encode every o' at sample time."""
    shaping: str = "paper"
    """How the bonus enters the reward. ``paper``: r + alpha^(T* - t*) r_e on a matched,
    non-goal o' (paper Eq. "demo_reward"). ``potential``: the same value as a potential,
    Phi(o) = alpha^(T* - t*) r_e where o is matched (else 0), added as
    r + gamma^k Phi(o_{t+k}) - Phi(o_t) (Phi = 0 after a termination; k the steps a
    batch row sums), which leaves the optimal policy unchanged (Ng et al. 1999); the
    paper's form makes lingering on matched states near the goal cost ~0 per step instead
    of r_live, halving finishing's lead over lingering (r_done 100: ~100 instead of ~200)."""


@dataclass
class TrainConfig:
    method: str = "full"
    """rad, rad+is, rad+is+vc or full (= rad+is+vc + exploration reward)."""
    steps: int = 100_000
    """Env-step budget."""
    seed: int = 0
    """Seed of torch, numpy and the env."""
    num_seed_steps: int = 0
    """Initial env steps with uniform random actions (demos already fill the buffer)."""
    updates_per_step: float = 1.0
    """SAC updates per env step: a target ratio (1 = the paper's simulation, ~10 its
    robot). Fractions accumulate (0.5 = one update every 2nd step)."""
    update_after: int = 0
    """Env steps before the first SAC update."""
    update_burst: bool = False
    """At update_after, owe the updates of the steps before it at once (MoDem's world-model
    pre-training on its seeding data); otherwise they are never owed."""
    eval_every: int = 10
    """Evaluate every this many training episodes."""
    num_eval_episodes: int = 10
    """Episodes per evaluation (deterministic actions)."""
    release_eval_every: int = 0
    """Also evaluate as the authors' release does, for comparability with its curves:
    ``release_eval_episodes`` deterministic episodes at the first episode end at or after
    every multiple of this many env steps (the release: 20 every 2000), logged to
    ``eval_release.csv`` (``latentnn report/plot --eval release``). 0 = off. The run's own
    evaluation (``eval_every``) is unchanged and still drives ``stop_at_success``."""
    release_eval_episodes: int = 20
    """Episodes per release-protocol evaluation."""
    eval_average_beside: bool = False
    """With ``agent.eval_average_tau`` > 0: the run's own evaluations act with the online
    networks (as a run without averaging does) and, right after each, the averaged networks
    play the same episodes (the same start seeds), logged to ``eval_average.csv``
    (``latentnn report/plot --eval average``): both policies of one training run, compared
    on one trajectory. What follows the run's own evaluation follows the online policy
    then: ``stop_at_success``, the release-protocol evaluation and ``latentnn eval``.
    Off: evaluations act with the averaged networks only. Not changeable on resume (it
    changes what eval.csv measures)."""
    checkpoint_every: int = 2000
    """Write a checkpoint every this many env steps."""
    checkpoint_minutes: float = 10.0
    """Also write one (at the next episode end) when this much wall clock has passed since
    the last (0 = off), so a slow run (a robot at ~0.5 s per step) loses about this much
    to a crash, plus the episode, evaluation or model phase in progress."""
    log_every: int = 250
    """Write train/ metrics every this many env steps."""
    device: str = "auto"
    """auto (cuda if available), cpu or cuda."""
    fast_cpu: bool = True
    """On CPU: channels_last, and bf16 autocast where the CPU computes bf16 natively
    (AVX-512 BF16 / AMX; emulated bf16 is slower than fp32)."""
    num_threads: int = 0
    """torch threads; 0 = number of cores (async: the learner's, 0 = cores - 1; the actor
    uses one)."""
    heap_reuse: bool = False
    """On CPU under glibc (Linux): keep freed memory in the process for the next tensors
    instead of handing large blocks back to the kernel (``runtime.keep_heap``), so they are
    not page-faulted in again. In short benchmark processes (13 updates each; cpu preset,
    one thread, 4 per setting) a latent-model update went 352 -> 302 ms and a SAC update
    234 -> 188 ms, with 3759 -> 230 and 6683 -> 138 page faults per update
    (benchmarks/results/heap_reuse.md); in 10k-step Lift `full` runs at the same load no
    change showed (0.41-0.42 s per latent update and 274-282 ms per SAC update with it, 0.42
    s and 268 ms without; benchmarks/results/lift_model_share_2026-12-22/), so it is off by
    default. The cost: the process keeps up to ``runtime.HEAP_TRIM_BYTES`` of freed memory."""
    video_every_evals: int = 0
    """Save an eval video every this many evaluations (0 = never)."""
    video_size: int = 256
    """Camera side of eval-video frames in pixels, rendered again at that size (robosuite,
    PointMaze, fake; a robot server's frames are enlarged); 0 = the observation size. What
    the agent sees does not change."""
    stop_at_success: float = 0.0
    """End the run at the first eval whose success rate reaches this (0 = never)."""
    mode: str = "sync"
    """sync (act, then update; bit-reproducible) or async (an actor process steps the
    env while the learner updates; latentnn/parallel)."""
    max_lag: int = 100
    """async: the actor waits while the learner is more than this many updates behind
    updates_per_step x env steps (0 = never wait). Steps acted during a latent-model
    phase are not owed updates (the actor keeps acting; the paper's robot stopped).
    modem: its actor starts planning once the model has an update, so with 0 it plans
    during MoDem's burst of updates at ``modem.seed_steps`` with a model only a few
    updates old; with max_lag > 0 it waits for all but max_lag of them."""
    eval_lead: int = 400
    """async: while the actor evaluates, the learner may run this many updates ahead of
    updates_per_step x env steps (its core idles otherwise); the actor's next steps
    owe none until the ratio is back. Lift, cpu preset: 6.63 / 6.41 env steps/s with 400
    vs 6.29 / 6.20 with 0 (benchmarks/results/async_lead)."""
    pause_for_model: bool = False
    """async: stop acting during a latent-model phase (the paper's protocol)."""


@dataclass
class Config:
    env: EnvConfig = field(default_factory=EnvConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    coder: CoderConfig = field(default_factory=CoderConfig)
    modem: ModemConfig = field(default_factory=ModemConfig)
    dreamer: DreamerConfig = field(default_factory=DreamerConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    latent: LatentConfig = field(default_factory=LatentConfig)
    explore: ExploreConfig = field(default_factory=ExploreConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    preset: str = "paper"
    """Name of the preset the overrides came from (informational)."""


PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    # Same algorithm scaled for 2 CPU cores; sizes chosen by measurement
    # (benchmarks/results/update_speed.md).
    "cpu": {
        "env.image_size": 64,
        "env.crop_size": 56,
        "agent.hidden_dim": 256,
        # Lift, rad+is+vc, 3 seeds each: first eval >= 0.8 at 2994 / 5383 / 5441 env steps
        # with it vs 6351 / 8554 / not in 10k without (benchmarks/results/stability)
        "agent.critic_layernorm": True,
        # four stride-2 layers leave a 2x2 map at crop 56; two keep 9x9 (as at 112)
        "agent.encoder_strides": "2,2,1,1",
        # the latent model at ~1/4.5 of the cost per update of the one before (strides
        # 2,1,1, a 32-channel decoder, batches of 128): the release's model-encoder strides
        # 2,2,2, a 16-channel decoder and batches of 64, 0.49 vs 2.18 s (median, one thread,
        # loaded; benchmarks/results/latent_speed_cheap_b{64,128}_avx2.md). On the medium
        # maze (full, 3-step targets) the model's share of the wall clock fell from 0.59 to
        # ~0.23 and every seed still converged; on the Lift demos its first phase does not
        # collapse where the old one did (benchmarks/results/maze_cheap_model_2026-12-18/,
        # benchmarks/results/latent_phase_probe/)
        "latent.encoder_strides": "2,2,2",
        "latent.decoder_channels": 16,
        "latent.decoder_hidden": 64,
        "latent.dynamics_hidden": 128,
        "latent.batch_size": 64,
        # a fresher model than the paper's 5000-step schedule for the same budget (measured
        # with 250 updates every 1000 env steps instead of 1000 every 5000): on pointmaze_medium (4
        # seeds) the online bonus rate before the first success was 0.25 (0.49 for a
        # 5000-step variant with the mean image, 2 seeds) and every seed reached 80%
        # (4322 +/- 942 steps; rad 3 of 4 seeds, rad+is+vc 2 of 4);
        # benchmarks/results/maze_medium_bonus/. `--latent.model-every
        # 5000 --latent.max-updates 1000` is the paper's schedule.
        "latent.model_every": 1000,
        # 225, not 250: the model's share of a Lift `full` run's wall clock 0.217 / 0.195 /
        # 0.206 on 3 seeds (250: 0.248 / 0.251 / 0.211); 200 reached 80% later on 4 of 6
        # seeds (benchmarks/results/lift_model_share_2026-12-22/)
        "latent.max_updates": 225,
        "replay.capacity": 100_000,
        # modem: MoDem's schedules were set for 100k-step budgets; ours here are 10-20k,
        # so its seeding and decays are 5x shorter; planning at half width (~1/8 the cost)
        "modem.mlp_dim": 256,
        "modem.num_samples": 256,
        "modem.num_elites": 32,
        "modem.batch_size": 128,
        "modem.seed_steps": 1000,
        "modem.horizon_ramp_steps": 5000,
        "modem.std_decay_steps": 2500,
        "modem.demo_decay_steps": 10_000,
        # dreamerv2 at a third of its width, sequences of 32 (Lift episodes are 40 steps)
        "dreamer.deter_dim": 200,
        "dreamer.stoch_dim": 16,
        "dreamer.classes": 16,
        "dreamer.hidden_dim": 200,
        "dreamer.mlp_dim": 200,
        "dreamer.cnn_depth": 16,
        "dreamer.seq_len": 32,
    },
    "debug": {
        "env.image_size": 32,
        "env.crop_size": 28,
        "agent.encoder_channels": 8,
        "agent.encoder_strides": "2,2",
        "agent.feature_dim": 16,
        "agent.hidden_dim": 32,
        "replay.batch_size": 16,
        "replay.capacity": 5000,
        "latent.latent_dim": 4,
        "latent.encoder_channels": 8,
        "latent.encoder_hidden": 16,
        "latent.decoder_hidden": 16,
        "latent.decoder_channels": 8,
        "latent.dynamics_hidden": 16,
        "latent.batch_size": 16,
        "latent.model_every": 200,
        "latent.max_updates": 60,
        "latent.min_updates": 20,
        "latent.eval_every": 10,
        "train.eval_every": 5,
        "train.num_eval_episodes": 2,
        "train.checkpoint_every": 100,
        "train.log_every": 50,
        # bf16 and a second thread cost more than they save on nets this small
        "train.fast_cpu": False,
        "train.num_threads": 1,
        "modem.latent_dim": 8,
        "modem.mlp_dim": 32,
        "modem.encoder_channels": 8,
        "modem.num_samples": 32,
        "modem.num_elites": 8,
        "modem.iterations": 2,
        "modem.batch_size": 16,
        "modem.seed_steps": 40,
        "modem.bc_updates": 20,
        "modem.horizon_ramp_steps": 100,
        "modem.std_decay_steps": 100,
        "modem.demo_decay_steps": 200,
        "dreamer.deter_dim": 32,
        "dreamer.stoch_dim": 4,
        "dreamer.classes": 4,
        "dreamer.hidden_dim": 32,
        "dreamer.mlp_dim": 32,
        "dreamer.cnn_depth": 4,
        "dreamer.seq_len": 8,
        "dreamer.batch_size": 8,
        "dreamer.imag_horizon": 5,
        "dreamer.target_every": 10,
    },
}

# Defaults a method brings, applied after the preset and recipe and before explicit
# overrides (a flag always wins).
METHOD_DEFAULTS: dict[str, dict[str, Any]] = {
    # the paper ran MoDem (and DreamerV2) with fixed-length episodes
    "modem": {"env.fixed_length": True},
    "dreamerv2": {"env.fixed_length": True},
}


# Override sets for the latent model and its bonus, applied after the preset and before
# explicit overrides (so a flag always wins). ``paper`` = the field defaults.
RECIPES: dict[str, dict[str, Any]] = {
    "paper": {},
    "release": {
        "latent.lr": 1e-4,
        "latent.encoder_strides": "2,2,2",
        "latent.encoder_layernorm": False,
        "latent.decoder_std": 1.0,
        "latent.dynamics_weight": 1.0,
        "latent.next_recon_weight": 1.0,
        "latent.cov_noise": 0.01,
        "latent.stop_mse": 0.01,
        "latent.max_updates": 5000,
        "latent.model_every": 300,
        "explore.match": "release",
    },
}


def sections(cfg: Config) -> dict[str, Any]:
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name != "preset"}


def set_dotted(cfg: Config, key: str, value: Any) -> None:
    """Set ``section.field`` on ``cfg``, converting ``value`` to the field's type."""
    section_name, _, field_name = key.partition(".")
    section = sections(cfg).get(section_name)
    if section is None or field_name not in {f.name for f in dataclasses.fields(section)}:
        raise LatentnnError(f"unknown config key {key!r}")
    current = getattr(section, field_name)
    setattr(section, field_name, _convert(key, value, type(current)))


def _convert(key: str, value: Any, typ: type) -> Any:
    if isinstance(value, typ) and not (typ is int and isinstance(value, bool)):
        return value
    try:
        if typ is bool:
            if isinstance(value, str):
                if value.lower() in ("1", "true", "yes", "on"):
                    return True
                if value.lower() in ("0", "false", "no", "off"):
                    return False
                raise ValueError(value)
            return bool(value)
        if typ is int and isinstance(value, str):
            return int(value.replace("_", ""))
        return typ(value)
    except (TypeError, ValueError):
        raise LatentnnError(f"config key {key}: cannot read {value!r} as {typ.__name__}") from None


def make_config(preset: str = "paper", overrides: dict[str, Any] | None = None) -> Config:
    """Defaults, then the preset's overrides, then ``overrides``; resolved and validated."""
    if preset not in PRESETS:
        raise LatentnnError(f"unknown preset {preset!r}: choose one of {', '.join(PRESETS)}")
    cfg = Config(preset=preset)
    merged = {**PRESETS[preset], **(overrides or {})}
    recipe = str(merged.get("latent.recipe", cfg.latent.recipe))
    if recipe not in RECIPES:
        raise LatentnnError(f"unknown latent.recipe {recipe!r}: choose one of {', '.join(RECIPES)}")
    method = str(merged.get("train.method", cfg.train.method))
    for key, value in {
        **PRESETS[preset],
        **RECIPES[recipe],
        **METHOD_DEFAULTS.get(method, {}),
        **(overrides or {}),
    }.items():
        set_dotted(cfg, key, value)
    return resolve(cfg)


def sim_task(cfg: Config) -> str:
    """The task the run's env behaves as: a robot server's simulated task when it is one
    of ours, else ``env.task`` (a real robot, or the kinematic ``point`` arm: ``robot``)."""
    from latentnn.envs import TASKS

    if cfg.env.task == "robot" and cfg.robot.sim_task in TASKS:
        return cfg.robot.sim_task
    return cfg.env.task


def resolve(cfg: Config) -> Config:
    """Fill task-dependent defaults, apply the method's switches, validate."""
    from latentnn.envs import TASKS, default_max_steps

    e, t, r = cfg.env, cfg.train, cfg.replay
    if e.task not in TASKS:
        raise LatentnnError(f"unknown task {e.task!r}: choose one of {', '.join(TASKS)}")
    if t.method not in METHODS:
        raise LatentnnError(f"unknown method {t.method!r}: choose one of {', '.join(METHODS)}")
    if e.max_steps <= 0:
        e.max_steps = default_max_steps(sim_task(cfg))
    if r.demo_fraction < 0:
        r.demo_fraction = DEMO_FRACTION.get(e.task, 0.15)
    # The ablation ladder: rad -> +IS (p_d) -> +VC (value clipping) -> +exploration.
    if t.method == "rad":
        r.demo_fraction = 0.0
    cfg.agent.value_clip = t.method in ("rad+is+vc", "full", "coder")
    if t.method == "modem":
        m = cfg.modem
        r.batch_size = m.batch_size
        r.demo_fraction, r.demo_fraction_end, r.demo_decay_steps = (
            m.demo_start,
            m.demo_end,
            m.demo_decay_steps,
        )
        t.update_after, t.update_burst = m.seed_steps, True
    if t.method == "dreamerv2":  # demos are only the replay's initial content
        r.batch_size, r.demo_fraction = cfg.dreamer.batch_size, 0.0
        t.updates_per_step = 1.0 / cfg.dreamer.train_every
    validate(cfg)
    return cfg


def use_exploration(cfg: Config) -> bool:
    return cfg.train.method == "full"


def value_bounds(cfg: Config) -> tuple[float, float]:
    """TD-target clip range [r_live / (1 - gamma), r_done] (DESIGN.md: not the paper's
    printed (1 - gamma) r_live, which is a typo)."""
    low = cfg.env.r_live / (1.0 - cfg.agent.gamma)
    # a fixed-length episode may collect r_done on every remaining step
    high = cfg.env.r_done / (1.0 - cfg.agent.gamma) if cfg.env.fixed_length else cfg.env.r_done
    return low, high


def validate(cfg: Config) -> None:
    from latentnn.envs.base import check_image_size

    e = cfg.env
    check_image_size(e.image_size)
    if not 8 <= e.crop_size <= e.image_size:
        raise LatentnnError(f"crop_size {e.crop_size} must be in [8, image_size={e.image_size}]")
    if not (e.r_done > 0 > e.r_live):
        raise LatentnnError("need r_done > 0 > r_live (sparse reward, paper Eq. 1)")
    if abs(cfg.explore.bonus) > abs(e.r_live):
        raise LatentnnError(
            f"|explore.bonus| = {abs(cfg.explore.bonus)} must not exceed |r_live| = "
            f"{abs(e.r_live)}, or the value clip no longer bounds the return"
        )
    if not 0.0 <= cfg.replay.demo_fraction <= 1.0:
        raise LatentnnError(
            f"replay.demo_fraction must be in [0, 1], got {cfg.replay.demo_fraction}"
        )
    strides(cfg.agent.encoder_strides)
    if len(strides(cfg.latent.encoder_strides)) != 3:
        raise LatentnnError(
            f"latent.encoder_strides needs 3 values, got {cfg.latent.encoder_strides!r}"
        )
    if cfg.latent.recipe not in RECIPES:
        raise LatentnnError(
            f"unknown latent.recipe {cfg.latent.recipe!r}: choose one of {', '.join(RECIPES)}"
        )
    if (dist := cfg.dreamer.actor_dist) not in ACTOR_DISTS:
        raise LatentnnError(f"dreamer.actor_dist must be {' or '.join(ACTOR_DISTS)}, got {dist!r}")
    if cfg.explore.shaping not in ("paper", "potential"):
        raise LatentnnError(
            f"explore.shaping must be paper or potential, got {cfg.explore.shaping!r}"
        )
    if cfg.explore.match not in ("paper", "release"):
        raise LatentnnError(f"explore.match must be paper or release, got {cfg.explore.match!r}")
    if cfg.latent.decoder not in ("upsample", "broadcast"):
        raise LatentnnError(
            f"latent.decoder must be upsample or broadcast, got {cfg.latent.decoder!r}"
        )
    lat = cfg.latent
    if not all(math.isfinite(v) and v >= 0 for v in (lat.cov_noise, lat.stop_mse, lat.fg_weight)):
        raise LatentnnError(
            "latent.cov_noise, latent.stop_mse and latent.fg_weight must be finite and >= 0"
        )
    lo, hi = math.exp(LOG_STD_MIN), math.exp(LOG_STD_MAX)
    if lat.posterior_init_std != 0 and not lo < lat.posterior_init_std < hi:
        raise LatentnnError(
            f"latent.posterior_init_std must be 0 (off) or inside ({lo:.2g}, {hi:.3g}), the "
            f"posterior std's clamp, got {lat.posterior_init_std}"
        )
    if cfg.train.release_eval_every < 0 or cfg.train.release_eval_episodes < 1:
        raise LatentnnError(
            "train.release_eval_every must be >= 0 and train.release_eval_episodes >= 1, got "
            f"{cfg.train.release_eval_every} and {cfg.train.release_eval_episodes}"
        )
    if cfg.env.min_step_s < 0:
        raise LatentnnError(f"env.min_step_s must be >= 0, got {cfg.env.min_step_s}")
    if cfg.env.min_step_s > 0 and cfg.env.task == "robot":
        raise LatentnnError(
            "env.min_step_s is for simulated tasks: a robot server sets its own pace "
            "(latentnn robot-server --fault-latency-s)"
        )
    if cfg.train.checkpoint_minutes < 0:
        raise LatentnnError(
            f"train.checkpoint_minutes must be >= 0, got {cfg.train.checkpoint_minutes}"
        )
    if not 0.0 <= cfg.agent.eval_average_tau <= 1.0:
        raise LatentnnError(
            f"agent.eval_average_tau must be in [0, 1], got {cfg.agent.eval_average_tau}"
        )
    if cfg.train.eval_average_beside and cfg.agent.eval_average_tau == 0:
        raise LatentnnError(
            "train.eval_average_beside evaluates the averaged policy beside the online one: "
            "it needs agent.eval_average_tau > 0"
        )
    if not 0.0 < cfg.agent.gamma < 1.0:
        raise LatentnnError(f"agent.gamma must be in (0, 1), got {cfg.agent.gamma}")
    for name, value in (
        ("train.steps", cfg.train.steps),
        ("replay.batch_size", cfg.replay.batch_size),
        ("replay.capacity", cfg.replay.capacity),
        ("train.eval_every", cfg.train.eval_every),
        ("train.checkpoint_every", cfg.train.checkpoint_every),
        ("latent.model_every", cfg.latent.model_every),
        ("latent.max_updates", cfg.latent.max_updates),
    ):
        if value < 1:
            raise LatentnnError(f"{name} must be >= 1, got {value}")
    if cfg.latent.second_phase_after < 0:
        raise LatentnnError(
            f"latent.second_phase_after must be >= 0, got {cfg.latent.second_phase_after}"
        )
    if not 1 <= cfg.replay.n_step <= 20:
        raise LatentnnError(f"replay.n_step must be in [1, 20], got {cfg.replay.n_step}")
    r = cfg.replay
    if r.demo_fraction_end != -1.0 and not (0.0 <= r.demo_fraction_end <= 1.0):
        raise LatentnnError(
            f"replay.demo_fraction_end must be in [0, 1] or -1, got {r.demo_fraction_end}"
        )
    if r.demo_decay_steps < 0:
        raise LatentnnError(f"replay.demo_decay_steps must be >= 0, got {r.demo_decay_steps}")
    d = cfg.dreamer
    if cfg.train.method == "dreamerv2":
        if r.n_step != 1 or d.seq_len < 2 or d.imag_horizon < 1 or d.train_every < 1:
            raise LatentnnError(
                "dreamerv2 needs replay.n_step 1, dreamer.seq_len >= 2, imag_horizon >= 1 "
                "and train_every >= 1"
            )
        if e.image_size < 16 or e.image_size & (e.image_size - 1):
            raise LatentnnError(
                f"dreamerv2 needs a power-of-two env.image_size >= 16 (its conv encoder halves "
                f"the image down to 4 x 4), got {e.image_size}"
            )
    if cfg.train.method in ("modem", "dreamerv2") and cfg.agent.eval_average_tau > 0:
        raise LatentnnError(
            f"agent.eval_average_tau is a SAC setting; method {cfg.train.method} does not use it"
        )
    m = cfg.modem
    if cfg.train.method == "modem":
        if r.n_step != 1:
            raise LatentnnError(
                "replay.n_step is not used by method modem (its TD loss is "
                "per step of a sequence): leave it at 1"
            )
        if not (1 <= m.num_elites <= m.num_samples and m.horizon >= 1 and m.iterations >= 1):
            raise LatentnnError(
                f"modem needs 1 <= num_elites <= num_samples, horizon >= 1, iterations >= 1; "
                f"got {m.num_elites}, {m.num_samples}, {m.horizon}, {m.iterations}"
            )
        if m.frame_stack < 1:
            raise LatentnnError(f"modem.frame_stack must be >= 1, got {m.frame_stack}")
    if cfg.agent.encoder_chunk < 0:
        raise LatentnnError(f"agent.encoder_chunk must be >= 0, got {cfg.agent.encoder_chunk}")
    if cfg.train.mode not in ("sync", "async"):
        raise LatentnnError(f"train.mode must be sync or async, got {cfg.train.mode!r}")
    if not cfg.train.updates_per_step > 0 or min(cfg.train.max_lag, cfg.train.eval_lead) < 0:
        raise LatentnnError(
            f"need train.updates_per_step > 0 and train.max_lag, train.eval_lead >= 0, got "
            f"{cfg.train.updates_per_step}, {cfg.train.max_lag}, {cfg.train.eval_lead}"
        )
    if cfg.train.device not in ("auto", "cpu", "cuda"):
        raise LatentnnError(f"train.device must be auto, cpu or cuda, got {cfg.train.device!r}")


def strides(text: str) -> tuple[int, ...]:
    """``"2,2,1,1"`` -> (2, 2, 1, 1)."""
    try:
        out = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise LatentnnError(
            f"encoder strides must be comma-separated integers, got {text!r}"
        ) from None
    if not out or any(s not in (1, 2) for s in out):
        raise LatentnnError(f"encoder strides must each be 1 or 2, got {text!r}")
    return out


def to_dict(cfg: Config) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


#: fields added with a default that changes what a run of one method does: a config of
#: that method saved before the field existed ran as this value, so a resumed or re-read
#: run keeps it. field -> (methods, value)
SAVED_BEFORE: dict[str, tuple[tuple[str, ...], Any]] = {
    "modem.frame_stack": (("modem",), 1),
    "modem.plan_used_actions": (("modem",), False),
    "dreamer.act_used_actions": (("dreamerv2",), False),
    "dreamer.actor_dist": (("dreamerv2",), "tanh_normal"),
    "agent.act_used_actions": ((*LADDER, "coder"), False),  # the SAC methods
}


def saved_before(data: dict[str, Any]) -> dict[str, Any]:
    """The ``SAVED_BEFORE`` fields a saved config ``data`` lacks and whose method it ran:
    field -> the value that run used."""
    method = (data.get("train") or {}).get("method")
    out = {}
    for dotted, (methods, value) in SAVED_BEFORE.items():
        name, key = dotted.split(".")
        if method in methods and key not in (data.get(name) or {}):
            out[dotted] = value
    return out


def from_dict(data: dict[str, Any]) -> Config:
    """Rebuild a saved config (``config.yaml``) without re-applying presets; a field it
    predates takes the value it ran with (``saved_before``)."""
    cfg = Config(preset=data.get("preset", "paper"))
    for name in sections(cfg):
        for key, value in (data.get(name) or {}).items():
            set_dotted(cfg, f"{name}.{key}", value)
    for dotted, value in saved_before(data).items():
        set_dotted(cfg, dotted, value)
    return cfg


def field_docs() -> dict[str, tuple[type, str]]:
    """``section.field`` -> (type, docstring) for the CLI's --help."""
    import ast
    import inspect

    docs: dict[str, tuple[type, str]] = {}
    for name, section in sections(Config()).items():
        tree = ast.parse(inspect.getsource(type(section)))
        body = tree.body[0].body  # type: ignore[attr-defined]
        for node, nxt in zip(body, body[1:] + [None]):
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                doc = ""
                if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant):
                    doc = " ".join(str(nxt.value.value).split())
                docs[f"{name}.{node.target.id}"] = (type(getattr(section, node.target.id)), doc)
    return docs
