"""Formation graphs: range connectivity, Laplacian, bounds on epsilon, spanning trees.

Implements the graph side of thesis chapter 3 (sections 3.1, 3.3.1 and 3.3.3):

* the range graph of a formation (section 3.1.2): agents ``a_i`` and ``a_j`` are
  adjacent iff their nominal distance ``d_ij = ||c_ij||`` (eq. 3.17) is at most the
  common communication range ``r``;
* its adjacency, degree and Laplacian matrices (eqs. 3.1 and 3.2) and the count of
  connected components as the number of zero Laplacian eigenvalues (section 3.1.1);
* the collision and range conditions on the position uncertainty ``epsilon``
  (eqs. 3.18 and 3.19);
* spanning trees rooted at the leader for relaying waypoints parent to child
  (eq. 3.15), breadth-first or minimum-weight (footnote 3 of section 3.3.2).

Agents are identified by integer ids (thesis ``a1..a5`` are ids ``1..5``). Functions
take ``ids`` and ``positions`` -- an ``(M, 2)`` array of nominal formation positions,
row ``k`` belonging to ``ids[k]`` -- and return results in ids, never row indices.
Matrices (adjacency, degree, Laplacian) are indexed like ``positions``.

Pure math: no I/O, no messaging. One module a concept:

* :mod:`agents.formation.graph`: distances (eq. 3.17), the range graph, hop levels,
  adjacency, degree and Laplacian matrices (eqs. 3.1, 3.2) and connected components;
* :mod:`agents.formation.bounds`: the collision and range bounds on epsilon (eqs. 3.18, 3.19);
* :mod:`agents.formation.trees`: spanning trees rooted at the leader (eq. 3.15), BFS or MST,
  and their children, depths and paths;
* :mod:`auvfleet.agents.formation.report`: a formation's summary for ``auvfleet plan``, and the
  square grid formations of the benchmarks;
* :mod:`agents.formation.checks`: the input checks they share, and
  :class:`~agents.formation.checks.FormationDisconnected`.
"""
