"""Drive a simulated axis from Python through drive.api: enable, each mode, a switch while
enabled, the state, and a safe stop (docs/api.md). Run: python examples/api_move.py"""

from __future__ import annotations

from sim_backend.experiments import embedded_drive


def main() -> None:
    # The embedded simulated drive at 2 kHz; Drive.on_bus(BusConfig(...)) drives a bus ECU.
    with embedded_drive(rate_hz=2000.0) as drive:
        drive.enable()
        drive.velocity(600.0, accel_rpm_s=6000.0)  # ramp to 600 r/min in 0.1 s
        state = drive.wait(0.3)
        print(f"velocity: {state.speed_rpm:.1f} r/min, i_q {state.i_q:.3f} A")
        drive.torque(0.2)  # switched while enabled: no current step
        state = drive.wait(0.1)
        print(f"torque:   {state.speed_rpm:.1f} r/min, i_q {state.i_q:.3f} A")
        drive.velocity(0.0, accel_rpm_s=6000.0)
        drive.wait(0.3)
        start = drive.state().position_turn
        duration = drive.move(2.0, v_max_rpm=600.0, a_max_rpm_s=6000.0)
        state = drive.wait(duration + 0.2)
        print(
            f"position: moved {state.position_turn - start:.4f} turn in {duration:.3f} s, "
            f"following error {state.following_error_turn:.2e} turn, {state.cia402_state}"
        )
    # Leaving the block switched the power stage off, then closed the bus.


if __name__ == "__main__":
    main()
