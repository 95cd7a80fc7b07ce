"""Registers the ur_rtde backend and the ``dsbench hardware`` commands; imports nothing heavy."""

from dsbench.hookspecs import hookimpl


@hookimpl
def register_runners(register):
    register("ur5e/rtde", "dsbench_ur_rtde.robot:RTDERobot")
    register("ur5e/hardware-run", "dsbench_ur_rtde.session:run_session")


@hookimpl
def register_commands(cli):
    from dsbench_ur_rtde import commands

    commands.add_commands(cli)
