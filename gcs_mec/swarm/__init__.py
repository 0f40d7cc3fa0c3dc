"""The SITL stack on one machine: child processes (link emulator, vehicle hosts) around the MEC."""
