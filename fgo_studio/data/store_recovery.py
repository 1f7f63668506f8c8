"""Crash recovery of :class:`~fgo_studio.data.store.ReplayStore`: torn tails, foreign tails, stale partial keys.

Opening with ``mode="a"`` repairs only an append this store's writer marked as in progress (the
``appending`` record): it truncates arrays and ``episode_ends`` to the commit and removes the
arrays and ``*.partial`` temp files it left, so DP3's reader, which trusts ``meta/episode_ends``,
sees a consistent store again; partial (rendered) keys whose array was torn while being
(re)started are recreated empty. Rows or episode ends beyond the commit that no marked append
explains were written by something else (DP3's ``ReplayBuffer.add_episode``): the open refuses
and changes nothing, and :meth:`StoreRecovery.adopt` (``fgo-studio dataset adopt``) commits
them. Arrays the store never committed are never deleted.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from fgo_studio.errors import DatasetError
from fgo_studio.data.store_writer import StoreWriter, _lock_writer, _refuse_foreign_layout


class StoreRecovery(StoreWriter):
    """Recovery layer of :class:`~fgo_studio.data.store.ReplayStore`: what lies beyond the commit point
    (a torn append of ours is dropped, anyone else's refused or adopted)."""

    @classmethod
    def adopt(cls, path: str | os.PathLike) -> dict[str, Any]:
        """Commit episodes that another writer appended beyond the commit point (``dataset adopt``).

        DP3's ``ReplayBuffer.add_episode`` grows every array and ``meta/episode_ends`` but knows
        nothing of our commit record; this makes those episodes ours. Every complete key must
        then cover exactly the new ``episode_ends[-1]`` rows (a rendered key that does not is
        demoted to partial, to be rendered); arrays we never committed are left as they are.
        Returns ``{"path", "adopted", "n_episodes", "demoted", "ignored_arrays"}``.
        """
        path = os.fspath(path)
        if not os.path.isdir(path):
            raise DatasetError(f"no dataset at {path!r}: the folder does not exist")
        _refuse_foreign_layout(path)
        lock_fd = _lock_writer(path)
        try:
            store = cls(path, "a", lock_fd)
        except BaseException:
            os.close(lock_fd)
            raise
        with store:
            if store._attrs.get("appending") is not None:
                store._repair()  # our own torn append goes first; what remains beyond it is foreign
            return store._adopt_tail()

    def _adopt_tail(self) -> dict[str, Any]:
        ends_arr = self._root["meta"]["episode_ends"]
        data = self._root["data"]
        n_old, steps_old = self._n, self.n_steps
        all_ends = np.asarray(ends_arr[:], dtype=np.int64)
        new_ends = all_ends[n_old:]
        live = set(self._keys) | set(self._partial)
        ignored = sorted(k for k in data.array_keys() if k not in live)
        if len(new_ends) == 0:
            if any(v > 0 for v in self.foreign_tail()["rows"].values()):
                raise DatasetError(
                    f"{self.path!r} has rows beyond its {steps_old} committed steps but no episode ends for them "
                    f"({self.foreign_tail()['rows']}); they cannot be adopted as episodes: copy the folder and truncate by hand"
                )
            return {"path": self.path, "adopted": 0, "n_episodes": n_old, "demoted": [], "ignored_arrays": ignored}
        prev = np.concatenate([[steps_old], new_ends[:-1]])
        if np.any(new_ends <= prev):
            raise DatasetError(f"'meta/episode_ends' beyond the commit must be strictly increasing after {steps_old}, found {new_ends.tolist()[:20]}")
        total = int(new_ends[-1])
        derived = set(self._attrs.get("derived_keys", []))
        keys, partial = dict(self._keys), dict(self._partial)
        pinfo = dict(self._attrs.get("partial_info", {}))
        demoted = []
        for key in sorted(keys):
            rows = int(data[key].shape[0])
            if rows > total:
                raise DatasetError(f"'data/{key}' has {rows} rows, more than the last episode end {total}; cannot adopt: copy the folder and fix it by hand")
            if rows < total:
                if key not in derived:
                    raise DatasetError(
                        f"'data/{key}' has {rows} rows but the episode ends need {total}: the foreign episodes lack "
                        f"required key {key!r}; cannot adopt them"
                    )
                partial[key], pinfo[key] = n_old, keys.pop(key)
                demoted.append(key)
        for key in set(partial) | set(demoted):
            arr = data[key]
            if arr.shape[0] != total:
                arr.resize((total, *arr.shape[1:]))
        for key in keys:
            arr = data[key]
            if arr.dtype.kind == "f" and not np.all(np.isfinite(arr[steps_old:total])):
                raise DatasetError(f"the foreign rows of 'data/{key}' hold NaN or inf; cannot adopt them")
        adopted = [*self._attrs.get("adopted", []), {"first_episode": n_old, "n_episodes": len(new_ends)}]
        self._commit(n_episodes=len(all_ends), keys=keys, partial=partial, partial_info=pinfo, adopted=adopted)
        self._ends = all_ends
        return {"path": self.path, "adopted": len(new_ends), "n_episodes": self._n, "demoted": demoted, "ignored_arrays": ignored}

    def _repair(self) -> None:
        """Drop what our own torn append left beyond the commit point (mode ``"a"`` only).

        Only a tail that this store's writer marked as in progress (the ``appending`` record,
        committed before any array grows) is removed. Rows or episode ends beyond the commit that
        anything else wrote (DP3's ``ReplayBuffer.add_episode``, a hand edit) make the open fail
        instead, and nothing is changed; ``fgo-studio dataset adopt`` commits them.
        """
        data = self._root["data"]
        ends = self._root["meta"]["episode_ends"]
        pending = self._attrs.get("appending")
        if pending is None:
            self._refuse_foreign()
        else:
            for dirpath, _dirs, files in os.walk(self.path):
                for f in files:
                    if f.endswith(".partial"):
                        os.remove(os.path.join(dirpath, f))
            for key in pending.get("new_keys", []):
                if key in data and key not in self._keys and key not in self._partial:
                    del data[key]
        for key in self._stale_partial:
            rec = self._attrs["partial_info"][key]
            self._create_array(key, tuple(rec["shape"]), np.dtype(rec["dtype"]), self.n_steps)
        if self._stale_partial:
            self._commit(partial=self._partial)
            self._stale_partial = []
        if pending is not None:
            for key in set(self._keys) | set(self._partial):
                arr = data[key]
                if arr.shape[0] != self.n_steps:
                    arr.resize((self.n_steps, *arr.shape[1:]))
            if ends.shape[0] != self._n:
                ends.resize((self._n,))
            self._commit(_drop=("appending",))

    def foreign_tail(self) -> dict[str, Any]:
        """What lies beyond the commit point: ``{"episode_ends": extra ends, "rows": {key: extra rows}}``."""
        data = self._root["data"]
        extra_ends = int(self._root["meta"]["episode_ends"].shape[0]) - self._n
        rows = {}
        for key in sorted(set(self._keys) | set(self._partial)):
            extra = int(data[self._view(key).name].shape[0]) - self.n_steps
            if extra:
                rows[key] = extra
        return {"episode_ends": extra_ends, "rows": rows}

    def _refuse_foreign(self) -> None:
        """Raise ``DatasetError`` when :meth:`foreign_tail` is not empty (rows or ends no marked append explains)."""
        tail = self.foreign_tail()
        if tail["episode_ends"] == 0 and not any(v > 0 for v in tail["rows"].values()):
            return
        rows = ", ".join(f"{k} +{v}" for k, v in tail["rows"].items() if v > 0) or "none"
        raise DatasetError(
            f"{self.path!r} holds data beyond its {self._n} committed episodes ({self.n_steps} steps) that FGO Studio "
            f"did not write: {tail['episode_ends']} more episode ends in meta/episode_ends, extra rows: {rows} "
            f"(for example from DP3's ReplayBuffer.add_episode); nothing was changed. Run "
            f"'fgo-studio dataset adopt {self.path}' to commit them as episodes, or copy the folder and open the copy"
        )
