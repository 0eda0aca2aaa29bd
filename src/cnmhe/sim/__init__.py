"""The simulated world's side of the loop: plant, sensors, radio link, scenarios and rollouts."""

from cnmhe.sim._closed_loop import (
    Downlink,
    FrameOutput,
    LoopCarry,
    OnboardState,
    Uplink,
    command,
    frame_context,
    frame_keys,
    init_carry,
    make_rollout,
    onboard_frame,
    rollout,
    run_frames,
)
from cnmhe.sim._link import MAX_LATENCY_FRAMES, LinkConfig, LinkQueue, link_init, link_step
from cnmhe.sim._loop_types import (
    DESIGN_LATENCY_S,
    LOOP_PATHS,
    PRECISIONS,
    FlightRecord,
    LoopConfig,
    LoopPath,
    Precision,
    Scenario,
    cast_floats,
    latency_warning,
)
from cnmhe.sim._plant import (
    PlantOutput,
    PlantState,
    hover_state,
    hub_positions_w,
    plant_derivative,
    plant_output,
    plant_step,
)
from cnmhe.sim._rotor_aero import flapping_moment, rotor_thrust, thrust_change
from cnmhe.sim._route import ROUTE_FRAMES, route_scenario
from cnmhe.sim._scenario import (
    FRAME_DT,
    environment_scenario,
    n_frames_for,
    pad_field,
    scenario,
    stack_scenarios,
    training_scenario,
)
from cnmhe.sim._sensors import (
    CameraSettings,
    SensorBuffer,
    SensorConfig,
    SensorReadings,
    sensors_init,
    sensors_step,
)
from cnmhe.sim._simulate import (
    BATCH_TILE,
    PRNG_IMPL,
    batch_tiles,
    compiled_programs,
    sim_key,
    sim_keys,
    simulate,
    stack_estimators,
)

__all__ = [
    "CameraSettings", "DESIGN_LATENCY_S", "FRAME_DT", "FlightRecord", "LOOP_PATHS", "LinkConfig",
    "PRECISIONS", "Precision", "cast_floats", "BATCH_TILE", "batch_tiles",
    "LinkQueue", "LoopCarry", "LoopConfig", "LoopPath", "MAX_LATENCY_FRAMES", "PRNG_IMPL",
    "PlantOutput", "PlantState", "Scenario", "SensorBuffer", "SensorConfig", "SensorReadings",
    "compiled_programs", "environment_scenario", "hover_state", "hub_positions_w", "init_carry",
    "latency_warning", "link_init", "link_step", "make_rollout", "n_frames_for", "pad_field",
    "plant_derivative", "plant_output", "plant_step", "rollout", "run_frames", "scenario",
    "sensors_init", "sensors_step", "sim_key", "sim_keys", "simulate", "stack_estimators",
    "stack_scenarios", "training_scenario", "flapping_moment", "rotor_thrust", "thrust_change",
    "ROUTE_FRAMES", "route_scenario", "Downlink", "FrameOutput", "OnboardState", "Uplink",
    "command", "frame_context", "frame_keys", "onboard_frame",
]
