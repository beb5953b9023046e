"""Scripted action sequences (agent steps at frame skip 4) that reach known Atari game states.

They are used by the tests and by ``docs/atari.md`` to check RAM addresses against the
running game. Action ids are the minimal action sets of ALE (both games):
0 NOOP, 1 FIRE, 2 UP, 3 RIGHT, 4 LEFT, 5 DOWN, 6 UPRIGHT, 7 UPLEFT, 8 DOWNRIGHT, 9 DOWNLEFT;
MR's set goes on with the jumps 10 UPFIRE, 11 RIGHTFIRE, 12 LEFTFIRE, ...
"""
NOOP, FIRE, UP, RIGHT, LEFT, DOWN, UPRIGHT, UPLEFT, DOWNRIGHT, DOWNLEFT = range(10)
RIGHTFIRE, LEFTFIRE = 11, 12

#: MR, from the start of an episode: climb down the first (middle) ladder of room 1.
#: The agent reaches the ledge below (y 235 -> 192) after about 8 steps.
MR_LADDER_DOWN = [DOWN] * 10

#: MR, after MR_LADDER_DOWN: keep pressing DOWN. The conveyor belt carries the agent
#: off the left edge of the ledge; it falls (ram[88] > 0), dies on landing (one life
#: lost), plays the death animation (ram[55] 12 -> 0) and respawns at the start.
MR_FALL_TO_DEATH = [DOWN] * 32

#: MR, after MR_LADDER_DOWN: one step left, then a jump to the left off the ledge. The
#: jump's arc crosses into the left column (x < 51, sector 3) before the agent falls to
#: the floor and dies: a sector it never stands in.
MR_JUMP_OFF_LEDGE = [LEFT] + [LEFTFIRE] + [NOOP] * 14

#: MR, after MR_LADDER_DOWN: walk right against the conveyor, jump right and catch the
#: rope (x 109, ram[53] 4), the way to the right ledge and the key.
MR_JUMP_TO_ROPE = [RIGHT] * 10 + [RIGHTFIRE] + [NOOP] * 6

#: Venture, from a reset with noop_max=0: 25 no-ops (the start pause) then a walk
#: (each action for 2 steps) that enters room 1 through its lower door after about
#: 16 actions; the agent then waits until a room monster kills it (~1400 raw frames).
VENTURE_ENTER_ROOM1 = [NOOP] * 25 + [a for a in (8, 7, 6, 4, 4, 2, 2, 2, 3, 8, 7, 9, 6, 6, 9, 7, 7, 6, 6, 9)
                                     for _ in range(2)]
VENTURE_WAIT_FOR_DEATH = [NOOP] * 420
