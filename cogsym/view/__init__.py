"""Views of runs in a browser: the 3-D replay of a trajectory (:mod:`cogsym.view.replay`, drawn from
:mod:`cogsym.view.geometry`) and the page of a campaign's report (:mod:`cogsym.campaign.report_html`).

Every page is one HTML file that a browser opens from disk, with no server and no request: its
script and data are inside it (``templates/``).
"""
