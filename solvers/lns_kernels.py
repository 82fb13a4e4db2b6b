"""The compiled large-neighbourhood search of ``solvers.orienteering`` (numba): the moves on
a solution held in arrays, and the search loop that drives them.

A solution is ``seq`` [m, c+1] (route k visits ``seq[k, :count[k]]`` in order), ``count`` [m],
``used`` [m] (each route's travel) and ``where`` [n] (the route of each point, −1 if none).
Every kernel works on the arrays of one ``RoutingProblem`` (``start``, ``end``, ``budget``,
``score``, ``travel``, ``cost``) and changes the solution in place; ``run_search`` runs
the iterations (destroy, repair, improve, accept by annealing) and keeps the best solution it
met. ``solvers.orienteering`` says what the search does and runs it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

EPS = 1e-9  # budget tolerance inside the search (the TOP check uses 1e-6, as its README says)
EXPONENTS = np.array([0.5, 1.0, 1.0, 1.5, 2.0])  # repair rules tried, at random


@njit(cache=True)
def route_sums(seq, count, k, start, end, matrix):
    """Σ matrix along route k: start → seq[k, :count[k]] → end."""
    total = 0.0
    prev = start[k]
    for t in range(count[k]):
        total += matrix[prev, seq[k, t]]
        prev = seq[k, t]
    return total + matrix[prev, end[k]]


@njit(cache=True)
def routes_objective(seq, count, start, end, score, cost):
    total = 0.0
    for k in range(seq.shape[0]):
        for t in range(count[k]):
            total += score[seq[k, t]]
        total -= route_sums(seq, count, k, start, end, cost)
    return total


@njit(cache=True)
def _insert_at(seq, count, k, pos, u, where):
    for t in range(count[k], pos, -1):
        seq[k, t] = seq[k, t - 1]
    seq[k, pos] = u
    count[k] += 1
    where[u] = k


@njit(cache=True)
def _remove_at(seq, count, k, pos, where):
    u = seq[k, pos]
    for t in range(pos, count[k] - 1):
        seq[k, t] = seq[k, t + 1]
    count[k] -= 1
    where[u] = -1
    return u


@njit(cache=True)
def _node_at(seq, count, start, end, k, t):
    """Point at path position t of route k (0 = start, count+1 = end)."""
    if t == 0:
        return start[k]
    if t == count[k] + 1:
        return end[k]
    return seq[k, t - 1]


@njit(cache=True)
def _cheapest_insertion(seq, count, used, start, end, budget, travel, cost, u):
    """Best feasible (route, position) for u: least added cost, then least added travel."""
    best_k, best_pos = -1, -1
    best_dc, best_dt = np.inf, np.inf
    for k in range(seq.shape[0]):
        slack = budget[k] - used[k] + EPS
        prev = start[k]
        for pos in range(count[k] + 1):
            nxt = seq[k, pos] if pos < count[k] else end[k]
            dt = travel[prev, u] + travel[u, nxt] - travel[prev, nxt]
            if dt <= slack:
                dc = cost[prev, u] + cost[u, nxt] - cost[prev, nxt]
                if dc < best_dc - 1e-12 or (abs(dc - best_dc) <= 1e-12 and dt < best_dt):
                    best_k, best_pos, best_dc, best_dt = k, pos, dc, dt
            prev = nxt
    return best_k, best_pos, best_dc, best_dt


@njit(cache=True)
def _greedy_fill(seq, count, used, where, customers, start, end, budget, score, travel, cost,
                 noise, exponent):
    """Insert unvisited customers by (score − Δcost)/Δtravel^exponent, with noise, while any
    fits (exponent 0: by gain alone; larger: cheap detours first)."""
    inserted = 0
    while True:
        best_u, best_k, best_pos = -1, -1, -1
        best_ratio, best_dt = -np.inf, 0.0
        for i in range(customers.shape[0]):
            u = customers[i]
            if where[u] >= 0:
                continue
            k, pos, dc, dt = _cheapest_insertion(seq, count, used, start, end, budget, travel,
                                                 cost, u)
            if k < 0:
                continue
            gain = score[u] - dc
            if gain <= 0.0:
                continue
            ratio = gain / (max(dt, 0.0) + 1e-6) ** exponent
            if noise > 0.0:
                ratio *= 1.0 + noise * (2.0 * np.random.random() - 1.0)
            if ratio > best_ratio:
                best_u, best_k, best_pos, best_ratio, best_dt = u, k, pos, ratio, dt
        if best_u < 0:
            return inserted
        _insert_at(seq, count, best_k, best_pos, best_u, where)
        used[best_k] += best_dt
        inserted += 1


@njit(cache=True)
def _two_opt(seq, count, used, start, end, travel, cost, k, prefix):
    """2-opt on route k until no reversal lowers its cost (travel as the tie-break)."""
    improved_any = False
    n_path = count[k] + 2
    while True:
        # prefix[0..3, t]: forward travel, backward travel, forward cost, backward cost
        prefix[:, 0] = 0.0
        for t in range(n_path - 1):
            a = _node_at(seq, count, start, end, k, t)
            b = _node_at(seq, count, start, end, k, t + 1)
            prefix[0, t + 1] = prefix[0, t] + travel[a, b]
            prefix[1, t + 1] = prefix[1, t] + travel[b, a]
            prefix[2, t + 1] = prefix[2, t] + cost[a, b]
            prefix[3, t + 1] = prefix[3, t] + cost[b, a]
        best_gain_c, best_gain_t, best_i, best_j = 0.0, 0.0, -1, -1
        for i in range(1, n_path - 2):
            before = _node_at(seq, count, start, end, k, i - 1)
            first = _node_at(seq, count, start, end, k, i)
            for j in range(i + 1, n_path - 1):
                last = _node_at(seq, count, start, end, k, j)
                after = _node_at(seq, count, start, end, k, j + 1)
                dt = (travel[before, last] + (prefix[1, j] - prefix[1, i]) + travel[first, after]
                      - travel[before, first] - (prefix[0, j] - prefix[0, i])
                      - travel[last, after])
                dc = (cost[before, last] + (prefix[3, j] - prefix[3, i]) + cost[first, after]
                      - cost[before, first] - (prefix[2, j] - prefix[2, i]) - cost[last, after])
                if dt > EPS:
                    continue  # never lengthen the route: it must stay within its budget
                if -dc > best_gain_c + 1e-12 or (abs(dc + best_gain_c) <= 1e-12
                                                  and -dt > best_gain_t + 1e-12):
                    best_gain_c, best_gain_t, best_i, best_j = -dc, -dt, i, j
        if best_i < 0:
            return improved_any
        lo, hi = best_i - 1, best_j - 1  # path positions → seq positions
        while lo < hi:
            tmp = seq[k, lo]
            seq[k, lo] = seq[k, hi]
            seq[k, hi] = tmp
            lo += 1
            hi -= 1
        used[k] -= best_gain_t
        improved_any = True


@njit(cache=True)
def _relocate(seq, count, used, where, start, end, budget, travel, cost):
    """Move single customers to their best place in any route while that lowers the cost."""
    improved_any = False
    for k in range(seq.shape[0]):
        pos = 0
        while pos < count[k]:
            u = seq[k, pos]
            prev = seq[k, pos - 1] if pos > 0 else start[k]
            nxt = seq[k, pos + 1] if pos + 1 < count[k] else end[k]
            saved_t = travel[prev, u] + travel[u, nxt] - travel[prev, nxt]
            saved_c = cost[prev, u] + cost[u, nxt] - cost[prev, nxt]
            _remove_at(seq, count, k, pos, where)
            used[k] -= saved_t
            k2, pos2, dc, dt = _cheapest_insertion(seq, count, used, start, end, budget, travel,
                                                   cost, u)
            better = dc < saved_c - 1e-12 or (abs(dc - saved_c) <= 1e-12 and dt < saved_t - 1e-9)
            if k2 >= 0 and better:
                _insert_at(seq, count, k2, pos2, u, where)
                used[k2] += dt
                improved_any = True
                if k2 != k or pos2 <= pos:
                    continue  # the next customer of route k now sits at pos
                pos += 1
            else:
                _insert_at(seq, count, k, pos, u, where)
                used[k] += saved_t
                pos += 1
    return improved_any


@njit(cache=True)
def improve_routes(seq, count, used, where, customers, start, end, budget, score, travel, cost,
                   noise, exponent, prefix):
    """Fill, then shorten and refill until neither changes anything."""
    for _ in range(20):
        changed = _greedy_fill(seq, count, used, where, customers, start, end, budget, score,
                               travel, cost, noise, exponent) > 0
        for k in range(seq.shape[0]):
            changed |= _two_opt(seq, count, used, start, end, travel, cost, k, prefix)
        changed |= _relocate(seq, count, used, where, start, end, budget, travel, cost)
        if _greedy_fill(seq, count, used, where, customers, start, end, budget, score, travel,
                        cost, noise, exponent) > 0:
            changed = True
        if not changed:
            break


@njit(cache=True)
def _destroy(seq, count, used, where, start, end, travel, positions, q):
    """Remove about q customers: at random, a run of one route, or around a random one."""
    n_routes = seq.shape[0]
    total = 0
    for k in range(n_routes):
        total += count[k]
    if total == 0:
        return
    mode = np.random.randint(3)
    if mode == 1:  # a run of consecutive customers of one route
        k = np.random.randint(n_routes)
        if count[k] > 0:
            length = min(q, count[k])
            first = np.random.randint(count[k] - length + 1)
            for _ in range(length):
                _remove_at(seq, count, k, first, where)
            used[k] = route_sums(seq, count, k, start, end, travel)
            return
    # Customers in random order (mode 0) or by distance to a random visited one (mode 2).
    n = 0
    for k in range(n_routes):
        for t in range(count[k]):
            positions[n] = seq[k, t]
            n += 1
    keys = np.empty(n)
    if mode == 2:
        centre = positions[np.random.randint(n)]
        for i in range(n):
            keys[i] = travel[centre, positions[i]] + travel[positions[i], centre]
    else:
        for i in range(n):
            keys[i] = np.random.random()
    order = np.argsort(keys)
    for i in range(min(q, n)):
        u = positions[order[i]]
        k = where[u]
        for t in range(count[k]):
            if seq[k, t] == u:
                _remove_at(seq, count, k, t, where)
                break
    for k in range(n_routes):
        used[k] = route_sums(seq, count, k, start, end, travel)


@njit(cache=True, nogil=True)
def run_search(seq, count, used, where, customers, start, end, budget, score, travel, cost,
               iterations, temperature_start, temperature_end, seed, best_seq, best_count,
               best_value, restart_after):
    """``iterations`` rounds of destroy → repair → accept; the best solution is kept."""
    np.random.seed(seed)
    n_points = travel.shape[0]
    prefix = np.zeros((4, seq.shape[1] + 2))
    positions = np.empty(n_points, dtype=np.int64)
    cand_seq = seq.copy()
    cand_count = count.copy()
    cand_used = used.copy()
    cand_where = where.copy()
    current = routes_objective(seq, count, start, end, score, cost)
    best = best_value[0]
    since_best = 0
    for it in range(iterations):
        frac = it / max(iterations - 1, 1)
        temperature = temperature_start * (temperature_end / temperature_start) ** frac
        cand_seq[:] = seq
        cand_count[:] = count
        cand_used[:] = used
        cand_where[:] = where
        visited = 0
        for k in range(seq.shape[0]):
            visited += count[k]
        q = 1 + np.random.randint(max(2, min(30, visited // 4 + 2)))
        _destroy(cand_seq, cand_count, cand_used, cand_where, start, end, travel, positions, q)
        # Vary the repair rule between iterations: how greedy, and how much detours count.
        exponent = EXPONENTS[np.random.randint(len(EXPONENTS))]
        noise = 0.5 * np.random.random()
        improve_routes(cand_seq, cand_count, cand_used, cand_where, customers, start, end,
                       budget, score, travel, cost, noise, exponent, prefix)
        value = routes_objective(cand_seq, cand_count, start, end, score, cost)
        delta = value - current
        if delta >= -1e-12 or np.random.random() < math.exp(delta / temperature):
            seq[:] = cand_seq
            count[:] = cand_count
            used[:] = cand_used
            where[:] = cand_where
            current = value
            if value > best + 1e-12:
                best = value
                best_seq[:] = seq
                best_count[:] = count
                since_best = 0
        since_best += 1
        if since_best > restart_after:  # intensify: go back to the best solution found
            seq[:] = best_seq
            count[:] = best_count
            where[:] = -1
            for k in range(seq.shape[0]):
                for t in range(count[k]):
                    where[seq[k, t]] = k
                used[k] = route_sums(seq, count, k, start, end, travel)
            current = best
            since_best = 0
    best_value[0] = best
