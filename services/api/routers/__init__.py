"""The API's routes, one module per resource; app.create_app includes them in this order."""
from . import charts, health, plan_runs, plans, statistics, task_properties, task_results

ROUTERS = [m.router for m in (health, task_properties, task_results, statistics, charts, plan_runs, plans)]
