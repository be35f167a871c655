"""Matchers behind one interface (``dm_vo.matchers.base.Matcher``); ``create_matcher(name)`` builds one."""
