"""The demonstration dataset: a zarr v3 store (``store``) and its checked loader (``loader``).

Neither imports torch or pydrake, so training code can read a store anywhere numpy and zarr run.
"""

from .loader import (ACTION_PERIOD, ARMS, EXECUTE_STEPS, HORIZON, CorruptEpisodeError, Dataset,
                     DatasetWarning, Episode, Stage1Windows, Stage2Windows, action,
                     inspect_episode, load, observation, scan)
from .store import (SCHEMA_VERSION, DatasetError, EpisodeExistsError, EpisodeStore,
                    SchemaMismatchError, array_digest, episode_id, provenance)

__all__ = [
    "ACTION_PERIOD", "ARMS", "EXECUTE_STEPS", "HORIZON", "SCHEMA_VERSION", "CorruptEpisodeError",
    "Dataset", "DatasetError", "DatasetWarning", "Episode", "EpisodeExistsError", "EpisodeStore",
    "SchemaMismatchError", "Stage1Windows", "Stage2Windows", "action", "array_digest",
    "episode_id", "inspect_episode", "load", "observation", "provenance", "scan",
]
