"""Software in the loop: the SITL plant, the channel emulator and the swarm launcher.

Empty until the SITL swarm lands (see the README's roadmap); nothing here pretends
to be a vehicle yet.
"""
